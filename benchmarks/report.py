"""Writes one benchmark's section into BENCHMARKS.md, replacing that section and keeping the others."""

from __future__ import annotations

from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"


def write_section(title: str, table: str, output: Path = BENCHMARKS) -> None:
    """Replace the section headed ``title`` (up to the next ``## `` heading) with ``table``, or append it."""
    text = output.read_text() if output.exists() else "# Benchmarks\n"
    if title in text:
        start = text.index(title)
        end = text.find("\n## ", start + len(title))
        text = text[:start] + table + ("\n" + text[end + 1:] if end != -1 else "")
    else:
        text = text.rstrip() + "\n\n" + table
    output.write_text(text)
    print(f"wrote {output}")
