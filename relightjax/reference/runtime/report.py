"""The run-time-against-error experiment's report: Pareto fronts, the figure (error vs frame and
bake time) and the section of docs/performance.md between its ``runtime-vs-error`` markers."""

from __future__ import annotations

import os

import numpy as np

from .. import common
from .settings import BEGIN, END, FAMILIES, FAMILY_LABEL, MARKERS


def pareto_front(points: list, xkey: str, ykey: str = "rmse") -> list:
    """Indices of the points no other point dominates (``x <= and y <=``, one strictly), by x."""
    idx = []
    for i, p in enumerate(points):
        dominated = any((q[xkey] <= p[xkey] and q[ykey] <= p[ykey]) and (q[xkey] < p[xkey] or q[ykey] < p[ykey])
                        for j, q in enumerate(points) if j != i)
        if not dominated:
            idx.append(i)
    return sorted(idx, key=lambda i: (points[i][xkey], points[i][ykey]))


def add_fronts(report: dict) -> None:
    report["pareto"] = {}
    for name in report["scenes"]:
        pts = [p for p in report["points"] if p["scene"] == name]
        fr = {ax: [pts[i]["key"] for i in pareto_front(pts, x)] for ax, x in (("frame", "frame_ms"), ("bake", "bake_s"))}
        report["pareto"][name] = fr
        for p in pts:
            p["pareto_frame"] = p["key"] in fr["frame"]
            p["pareto_bake"] = p["key"] in fr["bake"]


def _knob_sort(family, knob):
    return knob[1] * 100 + knob[0] if family == "per_vertex" else knob


def figure(report: dict, path) -> None:
    """One column per scene; rows: error vs per-frame time, error vs bake time (log time)."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(report["scenes"])
    fig, axes = plt.subplots(2, len(scenes), figsize=(5.4 * max(len(scenes), 2), 9.0), squeeze=False)
    colors = {f: c for f, c in zip(("baseline",) + FAMILIES, plt.cm.tab10.colors)}
    for j, name in enumerate(scenes):
        pts = [p for p in report["points"] if p["scene"] == name]
        base = next(p for p in pts if "baseline" in p["families"])
        for i, (x, ax_name, title) in enumerate((("frame_ms", "frame", "per-frame time (ms)"),
                                                 ("bake_s", "bake", "bake time, offline (s)"))):
            ax = axes[i, j]
            for fam in FAMILIES:
                fp = sorted([p for p in pts if fam in p["families"]], key=lambda p: _knob_sort(fam, p["knobs"][fam]))
                if not fp:
                    continue
                line = fp if fam == "per_vertex" else sorted(fp + ([base] if base not in fp else []),
                                                            key=lambda p: p[x])
                ax.plot([p[x] for p in line], [p["rmse"] for p in line], "-", color=colors[fam], alpha=0.35, lw=1)
                ax.scatter([p[x] for p in fp], [p["rmse"] for p in fp], marker=MARKERS[fam], color=colors[fam],
                           s=36, label=FAMILY_LABEL[fam], zorder=3)
                for p in fp:
                    kn = p["knobs"][fam]
                    ax.annotate(f"{kn[0]}-{kn[1]}" if fam == "per_vertex" else f"{kn:g}", (p[x], p["rmse"]),
                                textcoords="offset points", xytext=(4, 3), fontsize=7, color=colors[fam])
            ax.scatter([base[x]], [base["rmse"]], marker="*", s=140, color="k", label=FAMILY_LABEL["baseline"],
                       zorder=4)
            front = [p for p in pts if p["key"] in report["pareto"][name][ax_name]]
            front.sort(key=lambda p: p[x])
            fx, fy = [p[x] for p in front], [p["rmse"] for p in front]
            ax.step(fx + [max(p[x] for p in pts) * 1.5], fy + [fy[-1]], where="post", color="crimson", lw=1.6,
                    alpha=0.8, label="Pareto front", zorder=2)
            ax.scatter(fx, fy, s=150, facecolors="none", edgecolors="crimson", lw=1.6, zorder=5)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%.3f"))
            ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%.3f"))
            ax.tick_params(axis="y", which="minor", labelsize=7)
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel(title)
            ax.set_ylabel("sRGB RMSE over geometry pixels (all targets; log)")
            ax.grid(True, which="both", alpha=0.25)
            sec = ax.secondary_yaxis("right", functions=(lambda r: -20 * np.log10(np.maximum(r, 1e-6)),
                                                         lambda p: 10 ** (-p / 20)))
            sec.set_ylabel("PSNR (dB)")
            sec.yaxis.set_major_locator(matplotlib.ticker.MultipleLocator(1.0))
            sec.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%.0f"))
            sec.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
            tri = pts[0]["triangles"]
            ax.set_title(f"{name} ({tri:,} triangles): error vs {ax_name} time", fontsize=10)
    handles = {}
    for ax in axes.flat:  # every family present in any panel, once
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _fmt_bake(p) -> str:
    return f"{p['bake_s']:.3g}" + ("" if p["bake_warm_measured"] else " (c)")


def _nf(p) -> str:
    """PSNR at the point's own size (and that size's noise floor), for lower resolutions."""
    if p.get("psnr_native") is None:
        return "-"
    f = p.get("noise_floor_psnr_native")
    return f"{p['psnr_native']:.2f}" + ("" if f is None else f" ({f:.1f})")


def _row(p, front_marks=True) -> str:
    marks = ""
    if front_marks:
        marks = " | " + ("F" if p.get("pareto_frame") else "") + ("B" if p.get("pareto_bake") else "")
    fam = ", ".join(p["families"])
    shared = " (s)" if p["frame_timing_shared_with"] else ""
    verts = f", {p['vertices']:,} vertices" if p["vertices"] else ""
    return (f"| {p['scene']} | {p['label']}{verts} | {fam} | {p['width']}x{p['height']} | {_fmt_bake(p)} "
            f"| {p['bake_cold_s']:.1f} | {p['frame_ms']:.2f}{shared} | {p['frame_ms_min']:.2f} | {p['rmse']:.4f} "
            f"| {p['psnr']:.2f} | {_nf(p)}{marks} |")


def summary(report: dict, tol_db: float = 0.25) -> list:
    """A few data-driven lines per scene: the baseline, the cheapest frame within ``tol_db`` of
    it, the best error and what it costs."""
    L = []
    for name in report["scenes"]:
        pts = [p for p in report["points"] if p["scene"] == name]
        b = next(p for p in pts if "baseline" in p["families"])
        near = min((p for p in pts if p["psnr"] >= b["psnr"] - tol_db), key=lambda p: p["frame_ms"])
        best = max(pts, key=lambda p: p["psnr"])
        worst = min(pts, key=lambda p: p["psnr"])
        L.append(f"- **{name}**: baseline {b['psnr']:.2f} dB, {b['frame_ms']:.1f} ms a frame, {b['bake_s']:.2g} s "
                 f"bake. Cheapest frame within {tol_db:g} dB of it: {near['label']} ({near['psnr']:.2f} dB, "
                 f"{near['frame_ms']:.1f} ms, {b['frame_ms'] / near['frame_ms']:.1f}x faster). Best: "
                 f"{best['label']} ({best['psnr']:.2f} dB, "
                 f"{best['psnr'] - b['psnr']:+.2f} dB for {best['frame_ms'] / b['frame_ms']:.1f}x the frame time). "
                 f"Worst: {worst['label']} ({worst['psnr'] - b['psnr']:+.2f} dB).")
    L.append("")
    return L


def _repeat_note(report) -> str:
    vals = {n: v.get("bake_repeat_max_s", report["config"]["bake_repeat_max_s"]) for n, v in report["scenes"].items()}
    if len(set(vals.values())) == 1:
        return f"{next(iter(vals.values())):g} s"
    return ", ".join(f"{v:g} s ({n})" for n, v in vals.items())


def markdown(report: dict, fig_rel: str = "performance_runtime_vs_error.png") -> str:
    L = []
    m = report["machine"]
    la = report["load_avg"]
    L.append("## Run time against error (`experiments/runtime_vs_error.py`)")
    L.append("")
    L.append("Regenerated by (settings `configs/runtime_vs_error.yaml`; raw numbers in "
             "`docs/performance_runtime_vs_error.json`):")
    L.append("")
    L.append(f"    {report['command']}")
    L.append("")
    L.append(f"Run {report['started']}, {report['total_s'] / 60:.1f} min wall time on {m['cpu']} "
             f"({m['cpu_count']} cores), jax {m['jax_version']}, float32. Load average (1 min) during the run: "
             f"{la['min']:.1f} to {la['max']:.1f}, median {la['median']:.1f} (sampled before every point); "
             f"5/15-min at the end {la['end'][1]:.1f} / {la['end'][2]:.1f}. The machine was shared: the ratios "
             "within one scene are the numbers to trust. Library: commit "
             f"{(report.get('library') or {}).get('commit')}"
             + (f", with uncommitted changes to {', '.join((report.get('library') or {}).get('modified'))}"
                if (report.get("library") or {}).get("modified") else "") + ".")
    L.append("")
    L.append("Each point moves one knob away from the baseline (per pixel, full resolution, hard sun in the "
             "frame, constant ambient, the scene's bake sun samples); the baseline belongs to every family "
             "whose knob it shares. Columns:")
    L.append("")
    L.append("- **RMSE**, **PSNR**: sRGB RMSE over the full-resolution pixels that see geometry, pooled over "
             "the scene's targets, against Mitsuba's path-traced ground truth at full resolution; PSNR = "
             "-20 log10 RMSE. An image made at a lower resolution is upsampled bilinearly to full "
             "resolution first (one reference for every point). Noise floor of the ground truth (PSNR of a "
             "second render of the photo with another seed against the photo) at full resolution: "
             + ", ".join(f"{n} {v['noise_floor_psnr']:.1f} dB" for n, v in report["scenes"].items()
                         if v.get("noise_floor_psnr") is not None) + ".")
    L.append("- **own size**: for an image made at a lower resolution, its PSNR at its own size, against the "
             "ground truth box-averaged to that size (Mitsuba's pixels are box-filtered, so that is its "
             "render at that size with more samples per pixel), over its own geometry pixels; in brackets "
             "the noise floor at that size, higher because box-averaging removes part of the Monte Carlo "
             "noise. Not comparable with the other points.")
    L.append(f"- **frame**: the mean over the targets of the median of {report['frames_note']} calls after a "
             "compile call, each ending with `block_until_ready`; **frame min** the same with each "
             "target's fastest call. (s): the frame computation is the same as an earlier point's (same "
             "shapes and options; only the baked data differ), so that timing is shared. An image made at a "
             "lower resolution is timed without the upsampling to display it; the upsampled ratio's frame "
             "includes its upsampling and the full-resolution multiply.")
    L.append("- **bake**: offline, once per photo: geometry, G-buffer, bake and Relighter build (per "
             "vertex: geometry, G-buffer and the per-vertex build), timed on a second, warm run. "
             f"(c): the cold run took over {_repeat_note(report)}, so the cold run is given (its own "
             "compilation included). **cold bake**: the first run, compiling what its options need (the "
             "G-buffer, a 1-sample bake and the Relighter build are compiled beforehand at every size, "
             "untimed).")
    L.append("")
    L.append(f"![error vs per-frame and bake time]({fig_rel})")
    L.append("")
    L.extend(summary(report))
    for ax, x, what in (("frame", "frame_ms", "per-frame time"), ("bake", "bake_s", "bake time")):
        L.append(f"### Pareto front: error vs {what}")
        L.append("")
        L.append("| scene | point | families | size | bake (s) | cold bake (s) | frame (ms) | frame min (ms) | RMSE "
                 "| PSNR (dB) | own size: PSNR (floor) |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|")
        for name in report["scenes"]:
            keys = report["pareto"][name][ax]
            pts = {p["key"]: p for p in report["points"] if p["scene"] == name}
            for k in keys:
                L.append(_row(pts[k], front_marks=False))
        L.append("")
    L.append("### All points")
    L.append("")
    L.append("F / B: on the Pareto front of error vs frame time / vs bake time.")
    L.append("")
    L.append("| scene | point | families | size | bake (s) | cold bake (s) | frame (ms) | frame min (ms) | RMSE "
             "| PSNR (dB) | own size: PSNR (floor) | front |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for p in report["points"]:
        L.append(_row(p))
    notes = report.get("notes") or []
    if notes:
        L.append("")
        L.extend(f"- {n}" for n in notes)
    return "\n".join(L)


def write_section(path, body: str) -> None:
    """Replace what lies between the markers of ``path`` (appended at the end when absent), in
    one read-modify-write; the rest of the file is left as it is."""
    common.write_section(path, body, BEGIN, END)
