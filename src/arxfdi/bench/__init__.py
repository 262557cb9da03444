"""The bench wing: every study that writes a page of docs/ (``arxfdi bench NAME``).

==================  ==============================  =====================================
``arxfdi bench``    module                          page
==================  ==============================  =====================================
``quality``         :mod:`~arxfdi.bench.quality`    docs/benchmarks.md
``default-mode``    :mod:`~arxfdi.bench.default_mode`  docs/default-mode.md
``speed``           :mod:`~arxfdi.bench.speed`      docs/performance.md
``real-data``       :mod:`~arxfdi.bench.realdata`   docs/real-data.md
``mimo``            :mod:`~arxfdi.bench.mimo`       docs/mimo.md
``winding``         :mod:`~arxfdi.bench.winding`    the winding section of docs/mimo.md
``reproduction``    :mod:`~arxfdi.bench.reproduction`  docs/reproduction.md
``heldout``         :mod:`~arxfdi.bench.heldout`    docs/heldout.md
``fleet``           :mod:`~arxfdi.bench.fleet`      the measured part of docs/fleet.md
``live``            :mod:`~arxfdi.bench.live`       the measured section of docs/live.md
``stochastic``      :mod:`~arxfdi.bench.stochastic`  docs/stochastic.md
``skab-baseline``   :mod:`~arxfdi.bench.skab_baseline`  docs/skab-baseline.md
==================  ==============================  =====================================

Each is also ``python -m arxfdi.bench.<module>``.  Their shared parts: seeded scenarios that
return their truth (:mod:`~arxfdi.bench.scenarios`), scores (:mod:`~arxfdi.bench.metrics`) and
the baseline detectors (:mod:`~arxfdi.bench.baselines`).

May import the whole library, the services (``live``, ``fleet``: their studies measure them)
included, and :mod:`arxfdi.demo`'s experiment definitions; nothing in the library imports
this wing.
"""

from __future__ import annotations

from pathlib import Path


def docs_dir() -> Path:
    """The repository's ``docs/`` when run from a source checkout, else ``./docs``."""
    repo = Path(__file__).resolve().parents[3]
    if (repo / "pyproject.toml").is_file() and (repo / "docs").is_dir():
        return repo / "docs"
    return Path("docs")


def repo_root() -> Path:
    """The source checkout this package runs from (or the working folder when installed)."""
    repo = Path(__file__).resolve().parents[3]
    return repo if (repo / "pyproject.toml").is_file() else Path.cwd()
