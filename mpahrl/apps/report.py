"""The demo's report page and its check in a headless browser.

``write_report`` puts one HTML page next to its media: the episode's video, the progressive
completion plot, the top-down pictures (the live G_r of every subtask, zeta, the base path),
the zeta 3-D page and learning curves when there are any. ``check_page`` opens the page in
headless Chromium (Playwright) and reports console errors, and media that did not load.
"""

from __future__ import annotations

import html
import json
import shutil
from pathlib import Path

from mpahrl.errors import EnvironmentSetupError

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/bin/chromium-browser", "/usr/bin/google-chrome")


def write_report(out: Path | str, title: str, summary: dict, sections: list[tuple[str, str]]) -> Path:
    """``<out>/report.html``: ``sections`` are (heading, HTML body) pairs; media paths in the
    bodies are relative to ``out``; ``summary`` is shown as a table of its scalar entries."""
    from mpahrl.atomic_io import write_text

    rows = "".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(_fmt(v))}</td></tr>"
        for k, v in summary.items()
        if not isinstance(v, (dict, list))
    )
    body = "".join(f"<section><h2>{html.escape(h)}</h2>{b}</section>" for h, b in sections)
    page = (
        "<!doctype html><html><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title>"
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "img,video{max-width:100%;border:1px solid #ccc}th{text-align:left;padding-right:1em}"
        "iframe{width:100%;height:520px;border:1px solid #ccc}</style></head><body>"
        f"<h1>{html.escape(title)}</h1><table>{rows}</table>{body}</body></html>"
    )
    path = Path(out) / "report.html"
    write_text(path, page)
    return path


def _fmt(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def img(src: str, alt: str) -> str:
    return f"<img src='{html.escape(src)}' alt='{html.escape(alt)}'>"


def video(src: str) -> str:
    return f"<video src='{html.escape(src)}' controls muted preload='auto'></video>"


def chromium_path() -> str:
    for c in CHROMIUM_CANDIDATES:
        if Path(c).is_file():
            return c
    found = shutil.which("chromium") or shutil.which("google-chrome")
    if found:
        return found
    raise EnvironmentSetupError(
        "no Chromium found for checking the report page: install it (apt install chromium) or run "
        "`python -m playwright install chromium`, or pass --no-page-check"
    )


def check_page(path: Path | str, wait_ms: int = 3000, screenshot: Path | str | None = None) -> dict:
    """Open ``path`` in headless Chromium: console errors, and each image / video / iframe that
    did not load. ``ok`` when there are none. ``screenshot``: also write a PNG of the page
    (WebGL renders in software, SwiftShader)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        raise EnvironmentSetupError(
            "checking the report page needs Playwright: `pip install playwright` (make setup installs it)"
        ) from e
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=chromium_path(),
            args=["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
        )
        try:
            page = browser.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(Path(path).resolve().as_uri())
            page.wait_for_timeout(wait_ms)
            media = page.evaluate(
                """() => ({
                    images: [...document.images].map(i => [i.getAttribute('src'), i.complete && i.naturalWidth > 0]),
                    videos: [...document.querySelectorAll('video')].map(v => [v.getAttribute('src'), v.readyState >= 2 && v.duration > 0]),
                })"""
            )
            # each file:// page is its own origin: read the frames through the browser, not the DOM
            media["frames"] = [
                [
                    Path(f.url).name,
                    f.url.startswith("file:")
                    and f.evaluate("document.body !== null && document.body.childElementCount > 0"),
                ]
                for f in page.frames[1:]
            ]
            if screenshot is not None:
                page.screenshot(path=str(screenshot))
        finally:
            browser.close()
    broken = [src for kind in ("images", "videos", "frames") for src, ok in media[kind] if not ok]
    return {
        "ok": not errors and not broken,
        "console_errors": errors,
        "broken_media": broken,
        "images": len(media["images"]),
        "videos": len(media["videos"]),
        "frames": len(media["frames"]),
    }


def json_block(d: dict) -> str:
    return f"<pre>{html.escape(json.dumps(d, indent=1, default=float))}</pre>"
