"""The README's pictures of the leaderboard website: its index and one dataset's page.

    python scripts/site_screenshots.py [--site leaderboards/site] [--out docs/img]

Headless Debian chromium through Playwright (`pip install 'offbench[browser]'`), 1200 px wide.
"""

from __future__ import annotations

import argparse
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-background-networking",
        "--disable-component-update"]
PAGES = {"site-index.png": "index.html",
         "site-dataset.png": "datasets/offbench__gridworld__partial-v1.html"}


def main() -> None:
    from playwright.sync_api import sync_playwright

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", type=Path, default=Path("leaderboards/site"))
    parser.add_argument("--out", type=Path, default=Path("docs/img"))
    args = parser.parse_args()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1200, "height": 900})
        for name, rel in PAGES.items():
            page.goto((args.site / rel).resolve().as_uri())
            page.wait_for_load_state("networkidle")
            page.screenshot(path=str(args.out / name), full_page=False)
            print(args.out / name)
        browser.close()


if __name__ == "__main__":
    main()
