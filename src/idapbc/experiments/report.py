"""``idapbc reproduce all``: both experiments and one report (Markdown and self-contained HTML)."""

from __future__ import annotations

import base64
import html
import importlib.resources
import os
import re
import time

from ..fileio import atomic_write_text
from . import acrobot, disk_on_disk
from .common import claims_table, run_metadata, solver_prose, write_json


def paper_notes() -> str:
    """The project's paper notes (docs/paper-notes.md), shipped inside the package."""
    try:
        return importlib.resources.files("idapbc").joinpath("data/paper-notes.md").read_text(encoding="utf-8")
    except (FileNotFoundError, OSError):  # pragma: no cover - broken install
        return "(paper notes not found in this installation)"


def run_all(out_dir: str, *, quick: bool = False, reading: str = "plant-half") -> dict:
    started = time.time()
    os.makedirs(out_dir, exist_ok=True)
    acro = acrobot.run(os.path.join(out_dir, "acrobot"), reading=reading, quick=quick)
    disk = disk_on_disk.run(os.path.join(out_dir, "disk-on-disk"), quick=quick)
    meta = run_metadata(started, solver=dict(acro["metadata"]["solver"]),
                        seeds={"note": "both experiments are deterministic"})
    md = combined_markdown(acro, disk, meta)
    atomic_write_text(os.path.join(out_dir, "report.md"), md)
    atomic_write_text(os.path.join(out_dir, "report.html"), markdown_to_html(md, out_dir, title="idapbc: reproduction"))
    summary = {"acrobot": [c["verdict"] for c in acro["claims"]],
               "disk-on-disk": [c["verdict"] for c in disk["claims"]], "metadata": meta}
    write_json(os.path.join(out_dir, "summary.json"), summary)
    return summary


def _prefix_images(md: str, prefix: str) -> str:
    return re.sub(r"!\[([^\]]*)\]\(([^)]+)\)", lambda m: f"![{m.group(1)}]({prefix}/{m.group(2)})", md)


def combined_markdown(acro: dict, disk: dict, meta: dict) -> str:
    a_md = acrobot.report_markdown(acro).replace("# ", "## ", 1)
    d_md = disk_on_disk.report_markdown(disk).replace("# ", "## ", 1)
    a_md = re.sub(r"^## (?!Acrobot)", "### ", a_md, flags=re.M)
    d_md = re.sub(r"^## (?!Disk)", "### ", d_md, flags=re.M)
    versions = ", ".join(f"{k} {v}" for k, v in meta["versions"].items())
    head = [
        "# Reproduction of Ryalat, Laila, ElMoaqet, \"Adaptive IDA-PBC for underactuated mechanical systems\" "
        "(IJCAS 2021)", "",
        "Produced by `idapbc reproduce all`. Every number below comes from the simulations of this run; "
        "every formula used was derived and verified by the library (see the paper notes at the end).", "",
        f"Run: {meta['date_utc']} UTC, wall time {meta['wall_time_s']} s, Python {meta['python']}, "
        f"JAX backend {meta['jax_backend']}; {versions}. Solver: {solver_prose(meta['solver'])}. "
        "Seeds: none needed (deterministic scenarios).", "",
        "## Claims at a glance", "", "### Acrobot with friction (§6.2)", "", claims_table(acro["claims"]), "",
        "### Disk-on-disk with an uncertain potential (§7.2)", "", claims_table(disk["claims"]), "",
    ]
    notes = re.sub(r"^# ", "## ", paper_notes(), flags=re.M)
    notes = re.sub(r"^## (?!Paper)", "### ", notes, flags=re.M)
    return "\n".join(head) + "\n" + _prefix_images(a_md, "acrobot") + "\n\n" + _prefix_images(d_md, "disk-on-disk") \
        + "\n\n" + notes + "\n"


# --------------------------------------------------------------------------- tiny Markdown -> HTML

def _inline(text: str) -> str:
    text = html.escape(text)
    text = re.sub(r"`([^`]+)`", r"<code>\1</code>", text)
    text = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", text)
    return text


def markdown_to_html(md: str, base_dir: str, *, title: str) -> str:
    """Convert the report's Markdown subset to one HTML page with the figures embedded (base64)."""
    out = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
           "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em;line-height:1.4}"
           "table{border-collapse:collapse;margin:0.5em 0;font-size:0.85em}td,th{border:1px solid #bbb;"
           "padding:3px 6px;vertical-align:top}th{background:#eee}img{max-width:100%}code{background:#f4f4f4}"
           "</style></head><body>"]
    lines = md.split("\n")
    i = 0
    para: list[str] = []

    def flush():
        if para:
            out.append("<p>" + _inline(" ".join(para)) + "</p>")
            para.clear()

    while i < len(lines):
        line = lines[i]
        img = re.fullmatch(r"!\[([^\]]*)\]\(([^)]+)\)", line.strip())
        if line.startswith("#"):
            flush()
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{_inline(line[level:].strip())}</h{level}>")
        elif img:
            flush()
            path = os.path.join(base_dir, img.group(2))
            if os.path.exists(path):
                with open(path, "rb") as fh:
                    data = base64.b64encode(fh.read()).decode()
                out.append(f"<p><img alt='{html.escape(img.group(1))}' src='data:image/png;base64,{data}'></p>")
            else:
                out.append(f"<p>[missing figure {html.escape(img.group(2))}]</p>")
        elif line.startswith("|"):
            flush()
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(lines[i])
                i += 1
            cells = [[c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", r.strip()[1:-1])]
                     for r in rows]
            body = [r for r in cells[1:] if not all(set(c) <= {"-", ":"} for c in r)]
            out.append("<table><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in cells[0]) + "</tr>")
            out += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body]
            out.append("</table>")
            continue
        elif line.startswith(("- ", "* ")):
            flush()
            out.append("<ul>")
            while i < len(lines) and lines[i].startswith(("- ", "* ")):
                out.append("<li>" + _inline(lines[i][2:]) + "</li>")
                i += 1
            out.append("</ul>")
            continue
        elif not line.strip():
            flush()
        else:
            para.append(line)
        i += 1
    flush()
    out.append("</body></html>")
    return "\n".join(out)
