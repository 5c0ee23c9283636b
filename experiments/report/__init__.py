"""The speed-against-accuracy report: `python -m experiments.report --out DIR`.

The runner is :mod:`experiments.report._runner`; the sections are `_pareto`, `_large`,
`_solvers`, `_size`, `_size_large`, `_seed` and `_stability`, on `_common`, `_cornell`
and `_fit`."""

from ._runner import MODES as MODES
from ._runner import RUN_ORDER as RUN_ORDER
from ._runner import SECTION_ORDER as SECTION_ORDER
from ._runner import TITLES as TITLES
from ._runner import build_parser as build_parser
from ._runner import main as main
from ._runner import print_headline as print_headline
from ._runner import run_compile_cache as run_compile_cache
from ._runner import run_report as run_report
