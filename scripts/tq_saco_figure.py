"""The TQ/SACo figure: each algorithm's final normalized score against the dataset
measures of Schweighofer et al. (2022), over every committed leaderboard.

Reads the committed leaderboard JSON (``leaderboards/*.json``, read-only) and the
datasets' TQ and SACo (the catalog's, else measured from the bundled files), and writes
one PNG; the leaderboard site draws the same points interactively on its front page.

    python scripts/tq_saco_figure.py                    # writes docs/img/tq-saco.png
    python scripts/tq_saco_figure.py --boards DIR --out PATH

Byte for byte a function of its inputs (no timestamps; matplotlib's version left out).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from offbench.data import catalog_entries
from offbench.fs import atomic_write
from offbench.report import measures_plot
from offbench.report.leaderboard import read_docs

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boards", default=str(REPO / "leaderboards"),
                    help="folder of leaderboard JSON documents (default: the committed ones)")
    ap.add_argument("--out", default=str(REPO / "docs" / "img" / "tq-saco.png"),
                    help="PNG to write")
    args = ap.parse_args()
    docs = read_docs(Path(args.boards))
    pts = measures_plot.points(docs, catalog_entries())
    if not pts:
        raise SystemExit(f"no leaderboard of a standard dataset in {args.boards}")
    atomic_write(Path(args.out), measures_plot.draw_png(pts))
    datasets = len({p.dataset_id for p in pts})
    print(f"wrote {args.out}: {len(pts)} (dataset, algorithm) points over {datasets} datasets")


if __name__ == "__main__":
    main()
