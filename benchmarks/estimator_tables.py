"""Reproduce the seed paper's estimator tables on rendered test scenes (benchmarks/results/).

Writes, each as ``estimator_<table>.json`` + ``.md`` (atomically, the markdown carrying the
exact command):

* ``toy``: Tab. 1, cup and cube, single (M = 1) vs multi-hypothesis: VSS and ADI, ours beside
  the paper's;
* ``ambiguity``: ambiguity-detection accuracy per object and split by the ground-truth label,
  mean axis deviation (supplement, Tab. "Robust ambiguity detection"; paper: > 99% on
  unambiguous views, 82% on ambiguous ones, 24 deg);
* ``reliability``: Fig. 8's table, the multi model's errors on the views whose hypotheses'
  spread (RMS angle to the Karcher mean) is below a threshold, with the rejected share, on the
  ground-truth unambiguous views (the paper's protocol), plus spread quartile bins over all
  views;
* ``ablation``: the supplement's M ablation (rot./trans. error, VSS, ADD, ADI, F1) over the
  checkpoints given with ``--checkpoints``;
* ``distribution``: per object log-likelihood of the equivalent true rotations under the
  Bingham mixture over the modes, and the spread (Implicit-PDF's SYMSOL metrics);
* ``collapse``: issue 15's collapse measures per object and ground-truth ambiguity class
  (share of hypotheses within 15 deg of an equivalent true pose, covered share of the
  equivalent poses, spread, sigma_2), MH beside SH;
* ``eval_<name>``: the full ``eval-estimator`` table of each evaluated checkpoint.

Usage::

    MUJOCO_GL=egl python benchmarks/estimator_tables.py --multi assets/checkpoints/multi \\
        --single assets/checkpoints/single --num-images 50 --seed 0 --out benchmarks/results/ \\
        --figures docs/estimator
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import shlex
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ambigrasp.cli import parse_objects
from ambigrasp.envs.dataset import default_cache_dir
from ambigrasp.envs.estimator_eval import (
    EvaluationResult,
    aggregate,
    ambiguity_summary,
    collapse_summary,
    evaluate_estimator,
    format_value,
    load_for_evaluation,
    markdown_table,
    per_object_markdown,
    reliability_bins,
    reliability_table,
    write_figures,
)
from ambigrasp.fileio import write_json_atomic, write_text_atomic

TABLES = ("toy", "ambiguity", "reliability", "ablation", "distribution", "collapse")
TOY_OBJECTS = ("cup", "cube")

# Seed paper numbers (fractions), Tab. 1: synthetic toy dataset, SH (M = 1) vs MH (M = 30).
PAPER_TOY: dict[str, dict[str, float]] = {
    "cup": {"sh_vss": 0.970, "sh_adi": 1.0, "mh_vss": 0.981, "mh_adi": 1.0},
    "cube": {"sh_vss": 0.874, "sh_adi": 0.156, "mh_vss": 0.986, "mh_adi": 1.0},
}
# Sec. 4.3 and supplement: ambiguity detection on LineMOD/T-LESS.
PAPER_AMBIGUITY = {"accuracy_unambiguous": 0.99, "accuracy_ambiguous": 0.82, "axis_err_deg": 24.0}
# Fig. 8 (reliability, unambiguous LineMOD, M = 5): sigma, rot deg, trans mm, VSS, ADD, rejects.
PAPER_RELIABILITY = (
    ("< 0.05", 11.8, 39.4, 0.800, 0.377, 0.326),
    ("< 0.075", 13.8, 41.3, 0.791, 0.355, 0.182),
    ("< 0.10", 15.5, 43.0, 0.783, 0.343, 0.105),
    ("< 0.15", 17.3, 44.0, 0.777, 0.334, 0.040),
    ("< inf", 19.2, 44.8, 0.773, 0.327, 0.0),
)
# Supplement, ablation over M (unambiguous LineMOD): rot deg, trans mm, VSS, ADD, F1.
PAPER_ABLATION = {
    1: (17.9, 45.6, 0.768, 0.312, 0.916),
    2: (18.9, 44.3, 0.763, 0.328, 0.921),
    5: (17.4, 39.5, 0.782, 0.353, 0.934),
    10: (19.2, 45.6, 0.772, 0.313, 0.906),
    20: (18.7, 44.6, 0.774, 0.338, 0.927),
    30: (19.2, 44.9, 0.773, 0.327, 0.910),
    40: (22.5, 42.6, 0.774, 0.357, 0.910),
}


class Evaluations:
    """Evaluates each (checkpoint, objects) once per run, and reuses per-view records stored
    under ``records_dir`` by an earlier run with the same weights and protocol."""

    def __init__(
        self,
        num_images: int,
        seed: int,
        progress: bool,
        score_threshold: float | None,
        records_dir: Path | None,
        refine: bool = False,
    ):
        self.num_images, self.seed, self.progress = num_images, seed, progress
        self.score_threshold = score_threshold
        self.refine = refine
        self.records_dir = records_dir
        self._cache: dict[tuple[str, tuple[str, ...]], EvaluationResult] = {}
        self.timings_s: dict[str, float] = {}

    def get(
        self, spec: str, objects: Sequence[str], mode_check: str | None = None
    ) -> EvaluationResult:
        """Records of ``spec`` on ``objects``; ``mode_check="photometric"`` evaluates it with
        the photometric check and the render-equivalence test instead of its own."""
        ambiguity_test = "render" if mode_check == "photometric" else None
        est, stem = load_for_evaluation(spec, self.score_threshold, mode_check, ambiguity_test)
        key = (str(stem.resolve()), tuple(objects), mode_check)
        if key in self._cache:
            return self._cache[key]
        disk = self._disk_path(stem, objects, mode_check)
        if disk is not None and disk.is_file():
            result = EvaluationResult.from_dict(json.loads(disk.read_text()))
            print(f"reusing the per-view records in {disk}")
        else:
            start = time.perf_counter()
            result = evaluate_estimator(
                est, objects, self.num_images, self.seed, str(stem), self.progress, self.refine
            )
            self.timings_s[f"{stem.name} ({len(objects)} objects)"] = time.perf_counter() - start
            if disk is not None:
                write_json_atomic(disk, result.to_dict(include_views=True))
        self._cache[key] = result
        return result

    def _disk_path(
        self, stem: Path, objects: Sequence[str], mode_check: str | None = None
    ) -> Path | None:
        """Per-view records on disk, keyed by the weights' content, the protocol and the code
        that computes them (perception and envs sources), so that a change to either never
        reuses stale records."""
        if self.records_dir is None:
            return None
        h = hashlib.sha256(stem.with_suffix(".safetensors").read_bytes())
        h.update(stem.with_suffix(".json").read_bytes())
        h.update(_code_fingerprint())
        h.update(
            json.dumps(
                [
                    list(objects),
                    self.num_images,
                    self.seed,
                    self.score_threshold,
                    self.refine,
                    mode_check,
                ]
            ).encode()
        )
        return self.records_dir / f"{stem.name}-{h.hexdigest()[:16]}.json"


def _code_fingerprint() -> bytes:
    """sha256 of the sources of ``ambigrasp.perception`` and ``ambigrasp.envs``."""
    import ambigrasp.envs
    import ambigrasp.perception

    h = hashlib.sha256()
    for pkg in (ambigrasp.perception, ambigrasp.envs):
        for f in sorted(Path(pkg.__file__).parent.glob("*.py")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.digest()


def toy_table(multi: EvaluationResult, single: EvaluationResult | None) -> tuple[dict, str]:
    """Tab. 1: VSS and ADI of SH and MH on the cup and the cube, ours beside the paper's."""
    rows, doc = [], {}
    for name in TOY_OBJECTS:
        mh = aggregate(multi.records[name])
        sh = aggregate(single.records[name]) if single is not None else None
        paper = PAPER_TOY[name]
        ours = {
            "sh_vss": sh["vss"] if sh else None,
            "sh_adi": sh["adi"] if sh else None,
            "mh_vss": mh["vss"],
            "mh_adi": mh["adi"],
        }
        doc[name] = {"ours": ours, "paper": paper, "images": mh["images"]}
        cells = [name]
        for k in ("sh_vss", "sh_adi", "mh_vss", "mh_adi"):
            cells.append(f"{format_value(ours[k], 'pct')} ({format_value(paper[k], 'pct')})")
        rows.append(cells)
    header = ["Object", "SH VSS [%]", "SH ADI [%]", "MH VSS [%]", "MH ADI [%]"]
    md = markdown_table(header, rows)
    md += (
        "\nOurs (paper's Tab. 1 in brackets). SH: M = 1; MH: "
        f"M = {multi.num_hypotheses}. Targets of issue 4: MH ADI >= 98% and VSS >= 97% on both; "
        "SH failing on the cube.\n"
    )
    return doc, md


def ambiguity_table(
    multi: EvaluationResult, render: EvaluationResult | None = None
) -> tuple[dict, str]:
    """Per-object ambiguity detection accuracy and axis error, plus the pooled split; with
    ``render`` (the same checkpoint evaluated with the photometric check and the
    render-equivalence test) its accuracies beside the PCA test's."""
    per = {name: ambiguity_summary(recs) for name, recs in multi.records.items()}
    pooled = ambiguity_summary([r for recs in multi.records.values() for r in recs])
    per_r: dict[str, Any] = {}
    if render is not None:
        per_r = {name: ambiguity_summary(recs) for name, recs in render.records.items()}
        per_r["all"] = ambiguity_summary([r for recs in render.records.values() for r in recs])
    rows = []
    for name, s in {**per, "all": pooled}.items():
        row = [
            name,
            str(s["views"]),
            format_value(s["ambiguous_views"] / s["views"] if s["views"] else None, "pct"),
            format_value(s["accuracy"], "pct"),
            format_value(s["accuracy_unambiguous"], "pct"),
            format_value(s["accuracy_ambiguous"], "pct"),
            format_value(s["axis_err_deg"], "f1"),
            str(s["axis_views"]),
            format_value(s["sigma2_roc_auc"], "f2"),
        ]
        if render is not None:
            r = per_r.get(name, {})
            row += [
                format_value(r.get("accuracy_unambiguous"), "pct"),
                format_value(r.get("accuracy_ambiguous"), "pct"),
                format_value(r.get("axis_err_deg"), "f1"),
            ]
        rows.append(row)
    header = [
        "Object",
        "Views",
        "GT ambiguous [%]",
        "Accuracy [%]",
        "Acc. unambiguous views [%]",
        "Acc. ambiguous views [%]",
        "Axis err. [deg]",
        "Axis views",
        "sigma_2 ROC AUC",
    ]
    if render is not None:
        header += ["Render test: unamb. [%]", "Render test: amb. [%]", "Render test: axis [deg]"]
    md = "The checkpoint's own test (" + _test_name(multi) + "):\n\n"
    md += markdown_table(header, rows)
    md += (
        f"\nPaper (LineMOD/T-LESS): > {100 * PAPER_AMBIGUITY['accuracy_unambiguous']:.0f}% on "
        f"unambiguous views, {100 * PAPER_AMBIGUITY['accuracy_ambiguous']:.0f}% on ambiguous ones, "
        f"{PAPER_AMBIGUITY['axis_err_deg']:.0f} deg mean axis deviation. Issue 4 targets: >= 99%, "
        ">= 95%, <= 10 deg. Views with a detection; the axis error runs over ground-truth "
        "ambiguous views with a single axis (cube and box have several: no axis).\n"
    )
    doc = {"per_object": per, "all": pooled, "paper": PAPER_AMBIGUITY}
    if render is not None:
        doc["render_test"] = per_r
    return doc, md


def _test_name(res: EvaluationResult) -> str:
    return (
        str(res.settings.get("ambiguity_test", "?"))
        + " test, "
        + str(res.settings.get("mode_check", "?"))
        + " mode check"
    )


# Issue 15's targets (medians over views).
COLLAPSE_TARGETS = {
    "unambiguous_valid": 0.90,
    "unambiguous_spread_deg": 10.0,
    "ambiguous_valid": 0.80,
}


def collapse_table(multi: EvaluationResult, single: EvaluationResult | None) -> tuple[dict, str]:
    """Per object and ground-truth ambiguity class: does the pose set collapse where the view
    is unambiguous and cover the equivalent poses where it is not (medians over views)."""
    doc: dict[str, Any] = {}
    rows = []
    pools = {**multi.records, "all": [r for rs in multi.records.values() for r in rs]}
    for name, recs in pools.items():
        mh = collapse_summary(recs)
        sh = None
        if single is not None:
            srecs = (
                [r for rs in single.records.values() for r in rs]
                if name == "all"
                else single.records.get(name, [])
            )
            sh = collapse_summary(srecs) if srecs else None
        doc[name] = {"multi": mh, "single": sh}
        for cls in ("unambiguous", "ambiguous"):
            if cls not in mh:
                continue
            c = mh[cls]
            rows.append(
                [
                    name,
                    cls,
                    str(c["views"]),
                    format_value(c["valid_fraction"], "pct"),
                    format_value(c["covered_fraction"], "pct"),
                    format_value(c["spread_deg"], "f1"),
                    format_value(c["rotation_std_deg"], "f1"),
                    format_value(c["sigma2_median"], "f2"),
                    format_value(sh[cls]["valid_fraction"] if sh and cls in sh else None, "pct"),
                ]
            )
    header = [
        "Object",
        "GT class",
        "Views",
        "MH valid [%]",
        "MH covered [%]",
        "MH spread [deg]",
        "MH STD [deg]",
        "MH sigma_2",
        "SH valid [%]",
    ]
    md = markdown_table(header, rows)
    md += (
        "\nMedians over detected views. Valid: share of the M hypotheses within 15 deg of a pose "
        "equivalent to the ground truth; covered: share of the equivalent poses with a hypothesis "
        "within 15 deg (finite symmetry sets; continuous ones are sampled every few degrees, so "
        "it stays small there); spread: mean angle of a hypothesis to the nearest equivalent "
        "pose; STD: RMS angle about the Karcher mean; sigma_2: the PCA test's statistic "
        "(~0.51 for a uniform spread over SO(3)). Issue 15 targets: unambiguous views valid >= "
        "90% with spread <= 10 deg; ambiguous views valid >= 80%. Paper: the distribution "
        "collapses to a single outcome when the view identifies one pose (Sec. 3.4).\n"
    )
    return {"objects": doc, "targets": COLLAPSE_TARGETS}, md


def _pose_cells(row: Mapping[str, Any]) -> list[str]:
    return [
        format_value(row["rot_err_deg"], "f1"),
        format_value(row["trans_err_mm"], "f1"),
        format_value(row["vss"], "pct"),
        format_value(row["add"], "pct"),
        format_value(row["adi"], "pct"),
    ]


def _bins_markdown(
    bins: Sequence[Mapping[str, Any]], range_label: str, fmt: str, pose_header: Sequence[str]
) -> str:
    """Markdown of ``reliability_bins`` rows: bin, the key's range, views, pose metrics."""
    return markdown_table(
        ["Bin", range_label, "Views", *pose_header],
        [
            [
                str(r["bin"]),
                f"{fmt.format(r['min'])}-{fmt.format(r['max'])}",
                str(r["views"]),
                *_pose_cells(r),
            ]
            for r in bins
        ],
    )


def reliability_tables(multi: EvaluationResult) -> tuple[dict, str]:
    """Fig. 8: cumulative spread thresholds on unambiguous views; quartile bins on all."""
    every = [r for recs in multi.records.values() for r in recs]
    unamb = [r for r in every if r.detected and not r.gt_ambiguous]
    spreads = np.array([r.rotation_std_deg for r in unamb])
    thresholds = (
        sorted({float(np.quantile(spreads, q)) for q in (0.25, 0.5, 0.75, 0.9)})
        if len(spreads)
        else []
    )
    cumulative = reliability_table(unamb, [*thresholds, math.inf])
    bins = reliability_bins([r for r in every if r.detected], 4)
    header = ["STD <= [deg]", "Rot. [deg]", "Trans. [mm]", "VSS [%]", "ADD [%]", "ADI [%]"]
    rows = [
        [format_value(r["std_at_most_deg"], "f1"), *_pose_cells(r)]
        + [format_value(r["rejects"], "pct"), str(r["views"])]
        for r in cumulative
    ]
    md = "Ground-truth unambiguous views, cumulative spread thresholds (quantiles):\n\n"
    md += markdown_table([*header, "Rejects [%]", "Views"], rows)
    md += "\nPaper (Fig. 8, unambiguous LineMOD, sigma as printed):\n\n"
    md += markdown_table(
        ["STD sigma", "Rot. [deg]", "Trans. [mm]", "VSS [%]", "ADD [%]", "Rejects [%]"],
        [
            [s, f"{r:.1f}", f"{t:.1f}", f"{100 * v:.1f}", f"{100 * a:.1f}", f"{100 * j:.1f}"]
            for s, r, t, v, a, j in PAPER_RELIABILITY
        ],
    )
    md += "\nAll detected views (ambiguous ones included), spread quartile bins:\n\n"
    md += _bins_markdown(bins, "STD range [deg]", "{:.1f}", header[1:])
    agreement = reliability_bins([r for r in every if r.detected], 4, key="mode_score")
    if agreement:
        md += (
            "\nOurs: all detected views binned by the mode check's agreement of the chosen mode "
            "with the image (`PoseSet.mode_scores[best_mode]`; quartiles, lowest first):\n\n"
        )
        md += _bins_markdown(agreement, "Agreement range", "{:.3f}", header[1:])
    md += (
        "\nSTD: RMS angle of the hypotheses to their Karcher mean (`PoseSet.rotation_std_rad`, "
        "in degrees); rotation error symmetry-aware, ADD/ADI at 0.1 diameter.\n"
    )
    doc = {
        "unambiguous_cumulative": cumulative,
        "all_quartile_bins": bins,
        "all_mode_score_quartile_bins": agreement,
        "paper": [
            dict(zip(["std", "rot", "trans", "vss", "add", "rejects"], r, strict=True))
            for r in PAPER_RELIABILITY
        ],
    }
    return doc, md


def ablation_table(results: Sequence[tuple[str, EvaluationResult]]) -> tuple[dict, str]:
    """The supplement's M ablation: one row per checkpoint, pooled over the objects."""
    rows, doc = [], []
    for spec, res in results:
        pooled = aggregate([r for recs in res.records.values() for r in recs])
        m = res.num_hypotheses
        entry = {"checkpoint": spec, "num_hypotheses": m, **pooled}
        doc.append(entry)
        paper = PAPER_ABLATION.get(m)
        cells = [str(m), spec]
        cells += [
            format_value(pooled[k], kind)
            for k, kind in (
                ("rot_err_deg", "f1"),
                ("trans_err_mm", "f1"),
                ("vss", "pct"),
                ("add", "pct"),
                ("adi", "pct"),
                ("f1", "pct"),
            )
        ]
        cells.append(
            "–"
            if paper is None
            else f"{paper[0]:.1f} / {paper[1]:.1f} / {100 * paper[2]:.1f} / "
            f"{100 * paper[3]:.1f} / {100 * paper[4]:.1f}"
        )
        rows.append(cells)
    header = [
        "M",
        "Checkpoint",
        "Rot. [deg]",
        "Trans. [mm]",
        "VSS [%]",
        "ADD [%]",
        "ADI [%]",
        "F1 [%]",
        "Paper rot / trans / VSS / ADD / F1",
    ]
    objects = sorted({n for _, r in results for n in r.records})
    md = markdown_table(header, rows)
    md += f"\nPooled over {', '.join(objects)}; the paper's ablation is on unambiguous LineMOD.\n"
    return {"rows": doc, "paper": PAPER_ABLATION}, md


def distribution_table(
    multi: EvaluationResult, single: EvaluationResult | None
) -> tuple[dict, str]:
    """Implicit-PDF's SYMSOL metrics per object: log-likelihood and spread, MH beside SH."""
    doc, rows = {}, []
    for name, recs in multi.records.items():
        mh = aggregate(recs)
        sh = (
            aggregate(single.records[name])
            if single is not None and name in single.records
            else None
        )
        keys = (
            "log_likelihood",
            "log_likelihood_median",
            "spread_deg",
            "best_hyp_rot_err_deg",
            "rot_err_deg",
        )
        doc[name] = {
            "multi": {k: mh[k] for k in keys},
            "single": None if sh is None else {k: sh[k] for k in keys},
            "gt_ambiguous_fraction": mh["gt_ambiguous_fraction"],
        }
        rows.append(
            [
                name,
                format_value(mh["gt_ambiguous_fraction"], "pct"),
                format_value(mh["log_likelihood"], "f2"),
                format_value(mh["log_likelihood_median"], "f2"),
                format_value(sh["log_likelihood"] if sh else None, "f2"),
                format_value(mh["spread_deg"], "f1"),
                format_value(mh["best_hyp_rot_err_deg"], "f1"),
                format_value(mh["rot_err_deg"], "f1"),
                format_value(sh["rot_err_deg"] if sh else None, "f1"),
            ]
        )
    header = [
        "Object",
        "GT ambiguous [%]",
        "MH log-lik. (mean)",
        "MH log-lik. (median)",
        "SH log-lik. (mean)",
        "MH spread [deg]",
        "MH best hyp. [deg]",
        "MH rot. [deg]",
        "SH rot. [deg]",
    ]
    md = markdown_table(header, rows)
    md += (
        "\nLog-likelihood: mean over a view's equivalent true rotations of the log-density on "
        "SO(3) (volume pi^2; uniform = -2.29) of a Bingham mixture over the mean-shift modes, "
        "each fitted to its members, its concentrations capped at the checkpoint's calibrated "
        "per-class density_concentration, mixed with the uniform density by the class's "
        "calibrated density_uniform_weight (both of best validation log-likelihood, "
        "calibrate-estimator); SH: one isotropic Bingham at its estimate with its class's "
        "calibrated concentration and uniform weight. Spread: mean angle from a hypothesis to the "
        "nearest equivalent true pose. Rotation errors are medians, symmetry-aware.\n"
    )
    return doc, md


def _write(out: Path, table: str, doc: Any, md: str, header: str) -> None:
    write_json_atomic(out / f"estimator_{table}.json", doc)
    write_text_atomic(out / f"estimator_{table}.md", header + md)
    print(f"\n== {table} ==\n{md}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--multi", default="multi", help="multi-hypothesis checkpoint (stem)")
    parser.add_argument("--single", default=None, help="single-hypothesis (M = 1) checkpoint")
    parser.add_argument(
        "--checkpoints", default=None, help="comma list of stems for the M ablation"
    )
    parser.add_argument(
        "--objects", type=parse_objects, default="all", help="'all' or a comma list"
    )
    parser.add_argument(
        "--ablation-objects", type=parse_objects, default=None, help="default: --objects"
    )
    parser.add_argument(
        "--tables",
        default=None,
        help=f"comma list of {list(TABLES)}; default: all (ablation only with --checkpoints)",
    )
    parser.add_argument("--num-images", type=int, default=50, help="test scenes per object")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--score-threshold", type=float, default=None, help="override detection threshold"
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument(
        "--figures",
        default=None,
        help="write docs PNGs here (default and '': none; '.' for the current folder)",
    )
    parser.add_argument(
        "--figure-views", type=int, default=2, help="views per object in the figures"
    )
    parser.add_argument(
        "--records",
        type=Path,
        default=default_cache_dir() / "estimator-eval",
        help="per-view records are stored (and reused) here, outside the repository",
    )
    parser.add_argument("--no-records", action="store_true", help="neither store nor reuse")
    parser.add_argument(
        "--refine",
        action="store_true",
        help="refine every chosen pose (SH and MH) by render-and-compare",
    )
    parser.add_argument(
        "--no-render-test",
        action="store_true",
        help="skip the second evaluation of --multi with the photometric check and the render "
        "test (its accuracies beside the PCA test's in the ambiguity table)",
    )
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    if args.tables is None:
        tables = [t for t in TABLES if t != "ablation" or args.checkpoints]
    else:
        tables = [t.strip() for t in args.tables.split(",") if t.strip()]
    bad = [t for t in tables if t not in TABLES]
    if bad:
        parser.error(f"unknown --tables {bad}; allowed: {list(TABLES)}")
    if "ablation" in tables and not args.checkpoints:
        parser.error(
            "--tables ablation needs --checkpoints a,b,c (stems, e.g. M = 1, 2, 5, 10, 30)"
        )
    objects = list(args.objects)
    command = "python benchmarks/estimator_tables.py " + shlex.join(
        sys.argv[1:] if argv is None else list(argv)
    )
    header = f"Command: `MUJOCO_GL=egl {command}`\n\n"
    records_dir = None if args.no_records else args.records
    ev = Evaluations(
        args.num_images, args.seed, not args.quiet, args.score_threshold, records_dir, args.refine
    )
    start = time.perf_counter()
    try:
        needs_multi = any(
            t in tables for t in ("toy", "ambiguity", "reliability", "distribution", "collapse")
        )
        multi = ev.get(args.multi, objects) if needs_multi else None
        single = ev.get(args.single, objects) if args.single and needs_multi else None
    except (OSError, ValueError) as exc:
        print(f"estimator_tables: error: {exc}", file=sys.stderr)
        return 2
    for name, res in (("multi", multi), ("single", single)):
        if res is not None:
            _write(
                args.out,
                f"eval_{name}",
                res.to_dict(),
                per_object_markdown(res.to_dict()["per_object"]),
                header,
            )
    if multi is not None:
        if "toy" in tables:
            if not set(TOY_OBJECTS) <= set(objects):
                parser.error(f"--tables toy needs --objects to include {list(TOY_OBJECTS)}")
            _write(args.out, "toy", *toy_table(multi, single), header)
        if "ambiguity" in tables:
            render = None
            if not args.no_render_test and multi.settings.get("ambiguity_test") != "render":
                render = ev.get(args.multi, objects, mode_check="photometric")
            _write(args.out, "ambiguity", *ambiguity_table(multi, render), header)
        if "collapse" in tables:
            _write(args.out, "collapse", *collapse_table(multi, single), header)
        if "reliability" in tables:
            _write(args.out, "reliability", *reliability_tables(multi), header)
        if "distribution" in tables:
            _write(args.out, "distribution", *distribution_table(multi, single), header)
    if "ablation" in tables:
        specs = [s.strip() for s in args.checkpoints.split(",") if s.strip()]
        abl_objects = list(args.ablation_objects or objects)
        try:
            results = [(s, ev.get(s, abl_objects)) for s in specs]
        except (OSError, ValueError) as exc:
            print(f"estimator_tables: error: {exc}", file=sys.stderr)
            return 2
        _write(args.out, "ablation", *ablation_table(results), header)
    if args.figures:
        est, _ = load_for_evaluation(args.multi, args.score_threshold)
        sh = load_for_evaluation(args.single, args.score_threshold)[0] if args.single else None
        t0 = time.perf_counter()
        paths = write_figures(
            est, objects, Path(args.figures), args.seed, args.figure_views, single=sh
        )
        ev.timings_s["figures"] = time.perf_counter() - t0
        print(f"\nwrote {len(paths)} figures under {args.figures}")
    total = time.perf_counter() - start
    for k, v in ev.timings_s.items():
        print(f"time {k}: {v:.1f} s")
    print(f"time total: {total:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
