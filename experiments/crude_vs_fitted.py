"""Crude vs fitted light estimation on Mitsuba bundles: ``relightjax run configs/crude_vs_fitted.yaml``.

    python experiments/crude_vs_fitted.py                # the whole experiment
    python experiments/crude_vs_fitted.py --small        # the tiny version (tests/test_runner.py)

The experiment is :mod:`relightjax.reference.crude_vs_fitted`, run as the runner's ``crude_vs_fitted`` kind.
"""

from relightjax.experiment.runs import run_script

if __name__ == "__main__":
    raise SystemExit(run_script(__file__, "crude_vs_fitted.yaml", __doc__))
