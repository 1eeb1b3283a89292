"""Mitsuba bundles for the light-estimation experiments (issue 17): courtyard and clutter.

Photo + ground truths of every target (each target render is a second "photo" with a known
lighting), no white/aux renders. Reuses a complete bundle under ``outputs/estimate/<name>``.

    python experiments/estimate_bundles.py [--spp 64]
"""

from __future__ import annotations

import argparse
import os
import time

from relightjax.reference import mitsuba as rm
from relightjax.reference import scenes as families

SCENES = {"courtyard": {"family": "courtyard", "options": {"gnomon_card": True}},
          "clutter": {"family": "clutter", "options": {}}}


def ensure(name: str, out_root="outputs/estimate", spp: int = 64, width=640, height=480, log=print) -> str:
    s = SCENES[name]
    desc = families.build(s["family"], width, height, **s["options"])
    out = os.path.join(out_root, name)
    done = os.path.join(out, "reference.json")
    if os.path.isfile(done) and all(os.path.isfile(os.path.join(out, "gt", f"{t}.exr")) for t in desc.targets):
        log(f"[{name}] reusing {out}")
        return out
    t0 = time.perf_counter()
    rm.write_bundle(desc, out, spp=spp, max_depth=-1, white_renders=False,
                    extra={"estimate_bundle": {"spp": spp, **s}}, log=log)
    log(f"[{name}] rendered in {time.perf_counter() - t0:.0f} s")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("names", nargs="*", default=list(SCENES))
    a = ap.parse_args()
    for n in a.names:
        ensure(n, spp=a.spp)
