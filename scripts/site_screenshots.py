"""The docs' pictures of the leaderboard website: the front page at 400 and 1400 px, and
the index and one dataset's page at 1200 px.

    python scripts/site_screenshots.py [--runs leaderboards/runs] [--out docs/img]
    python scripts/site_screenshots.py --site SOME/site     (a site already built)

By default the site is built from the committed runs into a temporary folder (the
committed leaderboards/ is only read), with `python -m offbench.cli leaderboard build
--runs RUNS --out TMP --no-curves`, the Q-error tables beside RUNS copied in. Headless Debian chromium through Playwright
(`pip install 'offbench[browser]'`).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from offbench.report.leaderboard import QERROR_SUFFIX

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-background-networking",
        "--disable-component-update"]
# name: (page, viewport width, height of the picture: the page's top part)
SHOTS = {"front-400.png": ("index.html", 400, 1800),
         "front-1400.png": ("index.html", 1400, 1100),
         "site-dataset.png": ("datasets/offbench__gridworld__partial-v1.html", 1200, 900)}


def build(runs: Path, tmp: Path) -> Path:
    """The site of ``runs``, built by the CLI into ``tmp``; returns its folder. The
    grid worlds' Q-error tables beside ``runs`` (``offbench qerror``'s, which `leaderboard
    build` does not make) are copied in first, so their pages show them."""
    board = tmp / "board"
    cmd = [sys.executable, "-m", "offbench.cli", "leaderboard", "build", "--runs", str(runs),
           "--out", str(board), "--no-curves"]
    print("$", " ".join(cmd + ["--no-site"]), flush=True)
    subprocess.run(cmd + ["--no-site"], check=True)  # claims the folder, writes the tables
    for table in sorted(runs.parent.glob(f"*{QERROR_SUFFIX}.json")):
        shutil.copyfile(table, board / table.name)
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)
    return board / "site"


def shoot(site: Path, out: Path) -> None:
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        for name, (rel, width, height) in SHOTS.items():
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto((site / rel).resolve().as_uri())
            page.wait_for_load_state("networkidle")
            page.wait_for_function("[...document.querySelectorAll('div.plot')].every("
                                   "d => d.querySelector('.main-svg'))", timeout=120_000)
            page.screenshot(path=str(out / name), full_page=False)
            print(out / name, (out / name).stat().st_size, "bytes")
            page.close()
        browser.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("leaderboards/runs"))
    parser.add_argument("--site", type=Path, default=None,
                        help="a site already built (default: build one from --runs)")
    parser.add_argument("--out", type=Path, default=Path("docs/img"))
    args = parser.parse_args()
    if args.site is not None:
        shoot(args.site, args.out)
        return
    with tempfile.TemporaryDirectory(prefix="offbench-shots-") as tmp:
        shoot(build(args.runs, Path(tmp)), args.out)


if __name__ == "__main__":
    main()
