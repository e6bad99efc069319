"""A new plant has its compiled kernels loaded: the first SYNC of a wall-clock run must not pay numba's first call
(~0.4 s for the integrator, 3 ms for the right-hand side the truth log's ω̇l takes; the latter had made the first
answers late and a wall-clock run end in TPDO_LOST at cycle 0). Checked in a fresh process: the dispatchers hold
a compiled signature right after construction, before any advance."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_construction_loads_the_kernels_a_sync_calls() -> None:
    code = (
        "from pathlib import Path\n"
        "from hil.config import load_config\n"
        "from sim_plant import rodas4\n"
        "from sim_plant.plant import Plant\n"
        "assert not rodas4.rhs.signatures and not rodas4.advance_period.signatures\n"
        "Plant(load_config(Path('configs/paper.yaml')).plant)\n"
        "print(len(rodas4.rhs.signatures), len(rodas4.advance_period.signatures))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True,
                         timeout=300).stdout.split()
    assert out == ["1", "1"]
