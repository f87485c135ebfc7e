"""Host-in-the-loop simulation: plant, CAN view, scenarios, baselines, metrics, Monte Carlo,
reports and figures.
"""
