"""The tests here need a real vcan0: they are collected only when ``HIL_VCAN=1`` (set by tests/vcan/run.sh).

The normal host run ignores the directory entirely rather than listing the tests as skipped.
"""

from __future__ import annotations

import os

collect_ignore_glob: list[str] = [] if os.environ.get("HIL_VCAN") == "1" else ["test_*.py"]
