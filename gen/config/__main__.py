"""``python -m gen.config FILE...``: regenerate the configuration-key table in each Markdown file.

The table lives in docs/configuration.md (:data:`gen.config.schema.KEY_TABLE_DOC`).
"""

import sys
from pathlib import Path

from gen.config.schema import with_schema_table

for name in sys.argv[1:]:
    doc = Path(name)
    doc.write_text(with_schema_table(doc.read_text(encoding="utf-8")), encoding="utf-8")
