"""The one table writer of the benchmarks: each script's section of BENCHMARKS.md, replaced in place."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"


def publish(title: str, lines: Sequence[str], output: Path = BENCHMARKS) -> str:
    """Print the section ``title`` + ``lines`` and write it into ``output`` (see :func:`write_section`)."""
    text = "\n".join([title, "", *lines]) + "\n"
    print(text)
    write_section(title, text, output)
    return text


def write_section(title: str, table: str, output: Path = BENCHMARKS) -> None:
    """Replace the section headed ``title`` (up to the next ``## `` or topic ``# `` heading) with ``table``, or
    append it (a new section goes at the end: move it under its topic and into the contents by hand)."""
    text = output.read_text() if output.exists() else "# Benchmarks\n"
    if title in text:
        start = text.index(title)
        ends = [text.find(mark, start + len(title)) for mark in ("\n## ", "\n# ")]
        end = min((e for e in ends if e != -1), default=-1)
        text = text[:start] + table + ("\n" + text[end + 1:] if end != -1 else "")
    else:
        text = text.rstrip() + "\n\n" + table
    output.write_text(text)
    print(f"wrote {output}")
