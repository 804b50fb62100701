"""Several learning curves on one plot: the held-out metric against training clutters, with the
95% intervals `scripts/learning_curves.py` wrote, one line per architecture (and per curves folder).

    .venv/bin/python scripts/compare_curves.py runs/curves/desk-ldp-particle runs/curves/desk-ldp-object \
        --bar 0.90 --title "desk: relation accuracy on held-out adjacent pairs" --out docs/images/curves-desk-ldp.png

Reads each folder's ``curves.csv``; points of runs that have not finished are simply absent.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path


def read(folder: Path) -> dict[str, list[dict]]:
    path = folder / "curves.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist; expected the curves.csv of scripts/learning_curves.py")
    out: dict[str, list[dict]] = {}
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            out.setdefault(row["arch"], []).append(row)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("folders", nargs="+", type=Path, help="curves folders (each with a curves.csv)")
    p.add_argument("--out", required=True, type=Path, help="PNG to write")
    p.add_argument("--bar", type=float, help="draw this level as a dashed line (e.g. an issue's bar)")
    p.add_argument("--title", default="held-out metric against training clutters (95% CI)")
    p.add_argument("--up", action="store_true", help="direction curves: also draw always-up on the same objects "
                   "(the first folder's test_up column)")
    a = p.parse_args(argv)
    if a.out.suffix.lower() != ".png":
        print(f"compare_curves: error: --out {a.out} must end in .png", file=sys.stderr)
        return 2
    try:
        curves = [(folder, arch, rows) for folder in a.folders for arch, rows in read(folder).items()]
    except FileNotFoundError as e:
        print(f"compare_curves: error: {e}", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    metric = None
    for folder, arch, rows in curves:
        rows = sorted(rows, key=lambda r: int(r["clutters"]))
        n = [int(r["clutters"]) for r in rows]
        y = [float(r["test"]) for r in rows]
        err = [[v - float(r["test_ci_lo"]) for v, r in zip(y, rows)], [float(r["test_ci_hi"]) - v for v, r in zip(y, rows)]]
        ax.errorbar(n, y, yerr=err, marker="o", capsize=3, label=arch if len(a.folders) == len({c[1] for c in curves}) else f"{arch} ({folder.name})")
        metric = rows[0]["metric"]
    if a.up:
        folder, arch, rows = curves[0]
        rows = sorted((r for r in rows if r.get("test_up")), key=lambda r: int(r["clutters"]))
        if not rows:
            print(f"compare_curves: error: --up needs a test_up column; {folder / 'curves.csv'} has none", file=sys.stderr)
            return 2
        ax.plot([int(r["clutters"]) for r in rows], [float(r["test_up"]) for r in rows], ls=":", color="black", label="always up")
    if a.bar is not None:
        ax.axhline(a.bar, ls="--", color="grey", lw=1, label=f"bar {a.bar:g}")
    ax.set_xscale("log")
    ticks = sorted({int(r["clutters"]) for _, _, rows in curves for r in rows})
    ax.set_xticks(ticks, [str(t) for t in ticks])
    ax.minorticks_off()
    ax.set_xlabel("training clutters")
    ax.set_ylabel(f"held-out {metric}")
    ax.set_title(a.title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_name(a.out.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(a.out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
