"""Robustness campaigns: many vehicle variants x many dispersed launches, on dask.distributed (issue 14).

``spec`` reads a campaign file, ``chunks`` draws and launches one chunk of cars
(what a Dask worker runs), ``store`` keeps one Parquet partition per finished
chunk, ``runner`` schedules the chunks, ``summary`` turns the data into the
tables, the worst cars and the plots.
"""
