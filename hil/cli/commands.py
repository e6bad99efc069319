"""The commands of ``hil``: each one's module and its one-line help, so that ``hil --help`` (and the parsing of
one command) imports no command it does not run: a command's module imports what it runs (numba, cvxpy,
matplotlib, Dask: seconds)."""

from __future__ import annotations

# name → (module, help); the order is ``hil --help``'s
COMMANDS: dict[str, tuple[str, str]] = {
    "design": ("hil.cli.design", "design or certify the observer gain (LMI, float64 certificate)"),
    "run": ("hil.cli.run", "run the HIL loop on the rig or on the emulated rig"),
    "replay": ("hil.cli.replay", "re-run the observers over a run log; report.json, report.md and plots"),
    "doctor": ("hil.cli.doctor", "check a rig without changing anything (SDO reads only)"),
    "identify": ("hil.cli.identify", "measure the rig: friction map, FRF, grey-box fit, identified.yaml"),
    "export": ("hil.cli.export", "export what other tools read: the DBC of the cyclic frames"),
    "study": ("hil.cli.study", "run a study (grid and Monte Carlo of lockstep runs) on Dask"),
}


def help_of(name: str) -> str:
    return COMMANDS[name][1]
