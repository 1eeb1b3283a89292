"""Interreflection off / on / auto against Mitsuba: ``relightjax run configs/interreflection.yaml``.

    python experiments/interreflection.py                                  # the whole experiment
    python experiments/interreflection.py --scenes room --set transport.patches=4096

The experiment is :mod:`relightjax.reference.indirect_eval`, run as the runner's ``interreflection`` kind.
"""

from relightjax.experiment.runs import run_script

if __name__ == "__main__":
    raise SystemExit(run_script(__file__, "interreflection.yaml", __doc__))
