"""The studies: the benchmark, the paper reproduction, tuning, RL training and the reports' figures.

Each module is one study with a ``main(argv)``; the console script ``pneumatic-gym`` runs them as
subcommands (`pneumatic_gym.studies.cli`), and ``python -m benchmarks.<name>`` from a checkout runs
the same code. The studies sit on top of the library and the controllers (they import `controllers`);
nothing else in `pneumatic_gym` imports them.
"""

from __future__ import annotations

import os
import sys

__all__ = ["prog_name"]


def prog_name() -> str:
    """The program name a study's usage and error lines show, as it was started.

    Returns
    -------
    str
        ``pneumatic-gym SUB`` under the console script, ``python -m benchmarks.NAME`` from a checkout's
        entry point (both set ``sys.argv[0]``), else the script's file name.

    Examples
    --------
    >>> isinstance(prog_name(), str)
    True
    """
    return os.path.basename(sys.argv[0])
