"""A picture of a recording as Rerun's web viewer shows it, taken in headless Chromium.

    python bench/screenshot.py [runs/latest/viz.rrd] [--out docs/viz.png] [--wait 30]

Needs Debian's chromium (/usr/bin/chromium) and Playwright for Python (no browser download);
`make screenshot` installs both. The viewer is served on 127.0.0.1 only.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

from xskill.viz import viewer

CHROMIUM = "/usr/bin/chromium"
# Software WebGL (SwiftShader): there is no GPU; the rest keeps Chromium from phoning home.
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
WEB_PORT, GRPC_PORT = 9091, 9877


def screenshot(recording: Path, out: Path, wait_s: float, width: int, height: int) -> None:
    server = viewer.serve(recording, WEB_PORT, GRPC_PORT)
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(viewer.web_url(WEB_PORT, GRPC_PORT))
            # Real time, not virtual time: the wasm viewer needs it to load and render with the software rasteriser.
            time.sleep(wait_s)
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
            browser.close()
    finally:
        viewer.stop(server)
    print(f"screenshot: {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recording", nargs="?", type=Path, default=Path("runs/latest/viz.rrd"))
    parser.add_argument("--out", type=Path, default=Path("docs/viz.png"))
    parser.add_argument("--wait", type=float, default=30.0, help="seconds to let the viewer load and draw")
    parser.add_argument("--width", type=int, default=1600)
    parser.add_argument("--height", type=int, default=1000)
    args = parser.parse_args()
    if not args.recording.exists():
        raise SystemExit(f"{args.recording}: no recording (write one with `xskill viz`)")
    screenshot(args.recording, args.out, args.wait, args.width, args.height)


if __name__ == "__main__":
    main()
