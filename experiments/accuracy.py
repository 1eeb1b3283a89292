"""Accuracy of relightjax against Mitsuba 3 (courtyard, room, clutter): ``relightjax run configs/accuracy.yaml``.

    python experiments/accuracy.py                       # the same as relightjax run configs/accuracy.yaml
    python experiments/accuracy.py --scenes room --force # re-render one scene's bundle
    python experiments/accuracy.py --small --no-docs     # the config's tiny version, the run folder only

The experiment is :mod:`relightjax.reference.accuracy`, run as the runner's ``accuracy`` kind.
"""

from relightjax.experiment.runs import run_script

if __name__ == "__main__":
    raise SystemExit(run_script(__file__, "accuracy.yaml", __doc__))
