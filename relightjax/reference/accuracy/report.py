"""The accuracy experiment's report: the error figure and the generated tables of docs/accuracy.md."""

from __future__ import annotations

import os

import numpy as np

from ..common import srgb, write_section


def error_figure(report: dict, path, vmax: float = 0.15, step: int = 2) -> None:
    """Rows: scene/target. Columns: ground truth, ours, |ours - gt|, |oracle - gt|,
    |ours - oracle| (errors: mean absolute sRGB difference over channels, 0..``vmax``) and the
    interreflected share of the ground truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(n, t, im) for n, r in report["scenes"].items() for t, im in r.get("_images", {}).items()]
    if not rows:
        return
    cols = ["Mitsuba ground truth", "ours", "|ours - gt|", "|oracle - gt|", "|ours - oracle|",
            "interreflected share of gt"]
    H, W = rows[0][2]["gt"].shape[:2]
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(2.6 * len(cols), 2.6 * len(rows) * H / W + 0.6),
                             squeeze=False)
    for i, (n, t, im) in enumerate(rows):
        gt, ours, oracle, m = srgb(im["gt"]), srgb(im["ours"]), srgb(im["oracle"]), im["valid"]
        err = lambda a, b: np.where(m, np.abs(a - b).mean(-1), np.nan)
        panels = [(gt, None), (ours, None), (err(ours, gt), "magma"), (err(oracle, gt), "magma"),
                  (err(ours, oracle), "magma"),
                  (np.where(m, im["indirect_share"], np.nan) if im["indirect_share"] is not None else None, "viridis")]
        for j, (p, cmap) in enumerate(panels):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            if p is None:
                ax.axis("off")
                continue
            p = p[::step, ::step]
            if cmap is None:
                ax.imshow(p)
            else:
                ax.imshow(p, cmap=cmap, vmin=0, vmax=1.0 if cmap == "viridis" else vmax)
            if i == 0:
                ax.set_title(cols[j], fontsize=9)
        axes[i, 0].set_ylabel(f"{n}\n{t}", fontsize=9)
    fig.subplots_adjust(left=0.04, right=0.92, top=0.97, bottom=0.01, wspace=0.03, hspace=0.05)
    cax = fig.add_axes([0.93, 0.35, 0.012, 0.3])
    sm = plt.cm.ScalarMappable(cmap="magma", norm=plt.Normalize(0, vmax))
    fig.colorbar(sm, cax=cax).set_label("abs. sRGB error", fontsize=8)
    cax2 = fig.add_axes([0.93, 0.05, 0.012, 0.25])
    sm2 = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, 1))
    fig.colorbar(sm2, cax=cax2).set_label("interreflected share", fontsize=8)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=72)
    plt.close(fig)


BEGIN, END = "<!-- BEGIN GENERATED (experiments/accuracy.py) -->", "<!-- END GENERATED -->"


def _f(x, fmt="{:.2f}"):
    return "-" if x is None else fmt.format(x)


def _rows(report: dict):
    """``(scene, target, metrics)`` for every target of every scene of the report."""
    return [(n, t, m) for n, r in report["scenes"].items() for t, m in r["targets"].items()]


def markdown_tables(report: dict) -> str:
    """The generated part of ``docs/accuracy.md``: settings, the main table, the error budget."""
    L = []
    cfg = report["config"]
    L.append(f"Settings: {cfg['resolution'][0]}x{cfg['resolution'][1]}, Mitsuba path tracing "
             f"(max_depth {cfg['max_depth']}, {cfg['spp']} spp, seed {cfg['seed']}; all-white direct renders "
             f"{cfg['white_spp']} spp, direct-only world {cfg['aux_spp']} spp); "
             f"total run time {report['total_s'] / 60:.1f} min"
             + (f" ({report['machine']})" if report.get("machine") else "") + ".")
    L.append("")
    L.append("| scene | triangles | bake | per-vertex build | Mitsuba variant | render (s) |")
    L.append("|---|---|---|---|---|---|")
    for n, r in report["scenes"].items():
        t = r["timings"]
        rs = sum((r["reference"].get("render_seconds") or {}).values())
        L.append(f"| {n} | {r['triangles']} | {r['settings']['bake']['sun_samples']} sun samples, "
                 f"{t['prepare_s']:.1f} s | levels {r['settings']['vertex']['min_level']}-{r['settings']['vertex']['max_level']}, "
                 f"{_f(t.get('vertex_build_s'), '{:.1f}')} s, {t.get('vertex_vertices', '-')} vertices | "
                 f"{r['reference'].get('variant')} | "
                 f"{'reused' if t['bundle_reused'] else f'{rs:.0f}'} |")
    L.append("")
    L.append("PSNR in dB on sRGB; SSIM, mean CIEDE2000 and relative L1 (linear) given as "
             "ours / oracle / oracle_sky / per-vertex. `photo` = the original photo left unrelit. "
             "In the closed room Mitsuba's sky map is 0, so oracle_sky is the direct-light ratio "
             "`D_r / D_o`, undefined where no lamp reaches (hence its huge relative L1 and bias).")
    L.append("")
    L.append("| scene | target | PSNR ours | PSNR oracle | PSNR oracle_sky | PSNR per-vertex | PSNR photo "
             "| SSIM | ΔE2000 | rel. L1 |")
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    order = ("ours", "oracle", "oracle_sky", "vertex")
    for n, r in report["scenes"].items():
        for t, m in r["targets"].items():
            g = lambda meth, k, fmt="{:.2f}": _f(m.get(meth, {}).get(k), fmt)
            L.append(f"| {n} | {t} | **{g('ours', 'psnr')}** | {g('oracle', 'psnr')} | {g('oracle_sky', 'psnr')} "
                     f"| {g('vertex', 'psnr')} | {g('photo', 'psnr')} "
                     f"| {' / '.join(g(x, 'ssim', '{:.3f}') for x in order)} "
                     f"| {' / '.join(g(x, 'de2000', '{:.2f}') for x in order)} "
                     f"| {' / '.join(g(x, 'rel_l1', '{:.3f}') for x in order)} |")
    L.append("")
    L.append("Error budget. *Noise floor*: PSNR of a second render of the original lighting (another "
             "seed) against the photo - two Monte Carlo renders of the same image. *Direct-only world*: "
             "the same relighting done on Mitsuba `direct` renders (no interreflection) of the photo and "
             "the target. *Share of squared error*: where ours' / the oracle's squared sRGB error lies "
             "(regions overlap; pixel share in brackets): shadow edges (2 px around a > 30% jump of "
             "Mitsuba's direct light), geometric edges (1 px), low sky visibility (< 0.75), mostly "
             "interreflected (> 50% of the ground truth).")
    L.append("")
    L.append("| scene | target | noise floor | direct world: ours / oracle / oracle_sky | full: ours - oracle "
             "| shadow edges | geometry edges | low sky | interreflected |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for n, r in report["scenes"].items():
        nf = r.get("noise_floor") or {}
        for t, m in r["targets"].items():
            dw = m.get("direct_world")
            dws = " / ".join(_f(dw[x]["psnr"]) for x in ("ours", "oracle", "oracle_sky")) if dw else "-"
            reg = m["regions"]
            cells = []
            for k in ("shadow_edges", "geometry_edges", "low_sky", "indirect"):
                if k not in reg["pixel_share"]:
                    cells.append("-")
                    continue
                cells.append(f"{100 * reg['sq_error_share']['ours'][k]:.0f}% / "
                             f"{100 * reg['sq_error_share']['oracle'][k]:.0f}% "
                             f"({100 * reg['pixel_share'][k]:.0f}%)")
            gap = m["ours"]["psnr"] - m["oracle"]["psnr"]
            L.append(f"| {n} | {t} | {_f(nf.get('psnr'))} | {dws} | {gap:+.2f} dB | " + " | ".join(cells) + " |")
    L += ["", "Signed relative error `sum(method - gt) / sum(gt)` (linear) by surface orientation, ours / "
          "oracle / oracle_sky (pixel share in brackets; world +z is up in every scene).", "",
          "| scene | target | facing up | vertical | facing down |", "|---|---|---|---|---|"]
    fmt = lambda x: "-" if x is None else ("undef." if abs(x) > 9.99 else f"{100 * x:+.0f}%")
    for n, t, m in _rows(report):
        ob = m.get("orientation_bias")
        if not ob:
            continue
        cells = []
        for k in ("up", "vertical", "down"):
            b = [ob[x][k]["bias"] for x in ("ours", "oracle", "oracle_sky")]
            share = ob["ours"][k]["pixel_share"]
            cells.append("-" if b[0] is None else " / ".join(fmt(x) for x in b) + f" ({100 * share:.0f}%)")
        L.append(f"| {n} | {t} | " + " | ".join(cells) + " |")
    L += ["", "Signed relative error of ours by mesh part (parts seen by >= 1% of the geometry pixels; "
          "pixel share in brackets).", "", "| scene | target | per part |", "|---|---|---|"]
    for n, t, m in _rows(report):
        pb = m.get("part_bias")
        if pb:
            L.append(f"| {n} | {t} | " + ", ".join(f"{k} {100 * v['bias']:+.0f}% ({100 * v['pixel_share']:.0f}%)"
                                                   for k, v in pb.items()) + " |")
    drows = [(n, t, m) for n, t, m in _rows(report) if m.get("diagnostics")]
    if drows:
        L.append("")
        L.append("What the ours - oracle gap is made of (PSNR, dB): `ours soft` bakes the target's sun with "
                 "its 0.53 deg disc (ours draws a new sun's shadow hard); `ours soft, 2x2` also bakes both "
                 "lightings on 2x2 sub-pixel samples and takes the ratio of pixel averages, as Mitsuba's "
                 "pixels average their area (ours samples the pixel centre).")
        L.append("")
        L.append("| scene | target | ours | ours soft | ours soft, 2x2 | oracle |")
        L.append("|---|---|---|---|---|---|")
        for n, t, m in drows:
            dg = m["diagnostics"]
            L.append(f"| {n} | {t} | {m['ours']['psnr']:.2f} | {_f(dg.get('ours_soft', {}).get('psnr'))} | "
                     f"{_f(dg.get('ours_ss_soft', {}).get('psnr'))} | {m['oracle']['psnr']:.2f} |")
    return "\n".join(L)


DEFAULT_DOC = """# Accuracy against an independent renderer (Mitsuba 3)

Regenerate everything (bundles, `outputs/accuracy/accuracy.json`, the tables below and
`docs/accuracy_errors.png`):

    relightjax run configs/accuracy.yaml          # kind accuracy (paths relative to the config)

{begin}
{end}
"""


def write_markdown(report: dict, path) -> None:
    """Replace the generated block of ``path`` (keeping the hand-written text around it)."""
    write_section(path, markdown_tables(report), BEGIN, END, default=DEFAULT_DOC.format(begin=BEGIN, end=END))
