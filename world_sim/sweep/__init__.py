"""Parameter sweeps: a grid of in-process runs on ``dask.distributed`` (docs/sweeps.md)."""

from .cell import RESULT_KEYS, run_cell
from .runner import COLUMNS, SweepReport, load_results, run_sweep, write_results
from .spec import CONTROLLERS, Cell, SweepSpec, load_spec, parse_spec

__all__ = [
    "COLUMNS",
    "CONTROLLERS",
    "RESULT_KEYS",
    "Cell",
    "SweepReport",
    "SweepSpec",
    "load_results",
    "load_spec",
    "parse_spec",
    "run_cell",
    "run_sweep",
    "write_results",
]
