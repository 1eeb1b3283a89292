"""Run time against error: ``relightjax run configs/runtime_vs_error.yaml``.

    python experiments/runtime_vs_error.py               # the whole experiment (~10 min, 2 cores)
    python experiments/runtime_vs_error.py --small       # the config's tiny CI version (< 1 min)

The experiment is :mod:`relightjax.reference.runtime`, run as the runner's ``runtime_vs_error`` kind.
"""

from relightjax.experiment.runs import run_script

if __name__ == "__main__":
    raise SystemExit(run_script(__file__, "runtime_vs_error.yaml", __doc__))
