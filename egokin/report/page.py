"""Self-contained HTML pages (inline CSS, no scripts, relative links).

    page = Page("egokin report")
    page.heading("Table 1")
    page.html(tables.to_html(table))
    page.image("plots/success.png", "per-class success")
    page.video("videos/take.mp4", poster="videos/take.png")
    page.write("out/report.html")

Links are written relative to the page's folder, so the folder can be moved or
served as it is. Text is escaped; `html()` takes markup as it is.
"""

from __future__ import annotations

import html
import os

from egokin.io import atomic_write_text

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px;
       color: #222; line-height: 1.4; padding: 0 1em; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.92em; }
caption { font-weight: bold; text-align: left; padding: 0.3em 0; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #f0f0f0; }
.note { color: #666; font-size: 0.85em; margin-top: 0; }
figure { margin: 1em 0; }
figcaption { color: #555; font-size: 0.9em; }
img, video { max-width: 100%; }
code, pre { background: #f6f6f6; padding: 0.1em 0.3em; }
"""


class Page:
  """An HTML page built in order, written atomically."""

  def __init__(self, title: str):
    self.title = title
    self._parts: list[tuple[str, ...]] = []  # (kind, *fields)

  def heading(self, text: str, level: int = 2) -> None:
    self.html(f"<h{level}>{html.escape(text)}</h{level}>")

  def paragraph(self, text: str) -> None:
    self.html(f"<p>{html.escape(text)}</p>")

  def code(self, text: str) -> None:
    self.html(f"<pre>{html.escape(text)}</pre>")

  def html(self, markup: str) -> None:
    self._parts.append(("html", markup))

  def image(self, path: str, caption: str = "") -> None:
    self._parts.append(("image", path, caption))

  def video(self, path: str, caption: str = "", poster: str | None = None,
            web: str | None = None) -> None:
    """A video: `path` (mp4), `web` its WebM twin (played first where
    given), `poster` a still shown before playing."""
    self._parts.append(("video", path, caption, poster or "", web or ""))

  def link(self, path: str, text: str) -> None:
    self._parts.append(("link", path, text))

  def render(self, base_dir: str) -> str:
    """The page's HTML with links relative to `base_dir`."""
    base = os.path.abspath(base_dir)

    def rel(p: str) -> str:
      r = os.path.relpath(os.path.abspath(p), base).replace(os.sep, "/")
      return html.escape(r, quote=True)

    def caption(text: str) -> str:
      return f"<figcaption>{html.escape(text)}</figcaption>" if text else ""

    body = []
    for kind, *f in self._parts:
      if kind == "html":
        body.append(f[0])
      elif kind == "image":
        body.append(f'<figure><img src="{rel(f[0])}" alt="'
                    f'{html.escape(f[1], quote=True)}">{caption(f[1])}'
                    "</figure>")
      elif kind == "video":
        src, cap, poster, web = f
        frames = (f', or see <a href="{rel(poster)}">its frames</a>'
                  if poster else "")
        attr = f' poster="{rel(poster)}"' if poster else ""
        sources = (f'<source src="{rel(web)}" type="video/webm">'
                   if web else "") + \
            f'<source src="{rel(src)}" type="video/mp4">'
        note = ("" if web else f" (mp4v: if your browser does not play it, "
                f"download it{frames})")
        body.append(
            f'<figure><video controls preload="metadata"{attr}>{sources}'
            f"</video>{caption(cap)}<a href=\"{rel(src)}\">"
            f"{html.escape(os.path.basename(src))}</a>{note}</figure>")
      else:
        body.append(f'<p><a href="{rel(f[0])}">{html.escape(f[1])}</a></p>')
    title = html.escape(self.title)
    return ('<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{title}</title><style>{CSS}</style></head><body>"
            f"<h1>{title}</h1>\n" + "\n".join(body) + "\n</body></html>\n")

  def write(self, path: str) -> str:
    """Writes the page to `path` (links relative to its folder)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    atomic_write_text(path, self.render(folder))
    return path
