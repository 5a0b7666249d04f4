"""report.md -> report.html (Python-Markdown with tables), figures referenced side by side."""
from __future__ import annotations

from pathlib import Path

__all__ = ["write_html"]

STYLE = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; max-width: 1200px; margin: 2em auto;
       padding: 0 1em; line-height: 1.45; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; vertical-align: top; }
th { background: #f3f3f3; }
code { background: #f6f6f6; padding: 0 0.2em; font-size: 0.92em; }
blockquote { border-left: 4px solid #ddd; margin: 0.5em 0; padding: 0.2em 1em; color: #555; }
img { max-width: 100%; }
"""


def write_html(markdown_path: Path) -> Path:
    """Render ``report.md`` to ``report.html`` beside it (written atomically)."""
    import markdown

    md = Path(markdown_path).read_text(encoding="utf-8")
    body = markdown.markdown(md, extensions=["tables", "fenced_code"], output_format="html")
    title = md.splitlines()[0].lstrip("# ").strip() if md else "symform report"
    html = (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{title}</title>"
            f"<style>{STYLE}</style></head><body>\n{body}\n</body></html>\n")
    from ..fileio import write_text

    return write_text(Path(markdown_path).with_suffix(".html"), html)
