"""``idapbc reproduce all``: both experiments and one report (Markdown and self-contained HTML)."""

from __future__ import annotations

import base64
import html
import importlib.resources
import os
import re
import time
from typing import Any

from idapbc.core.fileio import atomic_write_text
from idapbc.errors import ReproduceError
from idapbc.experiments import acrobot, disk_on_disk, zoo
from idapbc.experiments.common import (
    Progress,
    claims_table,
    progress_step,
    run_metadata,
    sanitize,
    solver_prose,
    tally,
    write_json,
)


def paper_notes() -> str:
    """The project's paper notes (docs/paper-notes.md), shipped inside the package."""
    try:
        return importlib.resources.files("idapbc").joinpath("data/paper-notes.md").read_text(encoding="utf-8")
    except (FileNotFoundError, OSError):  # pragma: no cover - broken install
        return "(paper notes not found in this installation)"


def claim_lines(summary: dict) -> list[str]:
    """One line per claim: its id, the short claim and the verdict (for the CLI)."""
    out = []
    for name in summary["experiments"]:
        for c in summary[name]["claims"]:
            short = c.get("short") or str(c.get("statement", ""))[:50]
            out.append(f"  {c.get('id') or '-':<42} {short:<52} {c.get('verdict', 'no verdict')}")
    return out


#: Expected cost of each experiment in seconds on the reference 2-core machine (full, quick): the
#: weights of the progress estimate, split evenly over the experiment's stages.
_COST = {"acrobot": (85.0, 45.0), "disk-on-disk": (55.0, 35.0), "zoo": (70.0, 45.0), "estimation": (130.0, 60.0),
         "report": (5.0, 5.0)}

_STAMP = ".complete.json"


def _stamp(quick: bool, reading: str, noise_levels: bool = False) -> dict:
    from idapbc.core.cache import version

    return {"quick": quick, "reading": reading, "noise_levels": noise_levels, "version": version()}


def _kept(directory: str, stamp: dict) -> dict | None:
    """The payload of an experiment that an earlier run with the same options and code completed."""
    import json

    try:
        with open(os.path.join(directory, _STAMP), encoding="utf-8") as fh:
            done = json.load(fh)
        if done.get("stamp") != stamp:
            return None
        with open(os.path.join(directory, "metrics.json"), encoding="utf-8") as fh:
            payload = json.load(fh)
    except (OSError, ValueError):
        return None
    if done.get("markdown") is not None:
        payload["report_markdown"] = done["markdown"]
    return payload


def _complete(directory: str, stamp: dict, markdown: str | None = None) -> None:
    write_json(os.path.join(directory, _STAMP), {"stamp": stamp, "markdown": markdown})


def _run_one(name: str, directory: str, quick: bool, reading: str, noise_levels: bool, progress) -> dict:
    """One experiment of :func:`run_all` (in this process or a worker)."""
    if name == "acrobot":
        return acrobot.run(directory, reading=reading, quick=quick, progress=progress)
    if name == "disk-on-disk":
        return disk_on_disk.run(directory, quick=quick, progress=progress)
    if name == "zoo":
        return zoo.run(directory, quick=quick, progress=progress)
    from idapbc.experiments import estimation

    res = estimation.run(directory, quick=quick, noise_levels_study=noise_levels, progress=progress)
    return {"claims": res["claims"], "report_markdown": res["markdown"], "metadata": {}}


def _worker(name: str, directory: str, quick: bool, reading: str, noise_levels: bool, queue) -> dict:
    """Entry point of a worker process: a fresh interpreter, configured as the CLI configures it."""
    from idapbc.core._jax import configure

    configure()
    from idapbc.experiments.common import QueueProgress

    queue.put((name, None))  # started
    return _run_one(name, directory, quick, reading, noise_levels, QueueProgress(queue, name))


def _default_jobs() -> int:
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(2, n))


def run_all(out_dir: str, *, quick: bool = False, reading: str = "plant-half", progress: bool = True,
            resume: bool = True, noise_levels: bool = False, jobs: int | None = None, stream=None) -> dict:
    """Both experiments, the zoo systems and the estimation experiment, the combined report
    (report.md, report.html) and summary.json.

    ``jobs``: experiments run side by side in that many worker processes (default: 2 where two
    cores are available, else 1; ``1`` runs them in this process).  ``progress``: one line per
    finished stage on stderr (or ``stream``) with the time elapsed and an estimate of the time left.
    ``noise_levels``: the estimation experiment's full noise study too (about 20 minutes more on 2
    cores).  ``resume``: an experiment that an earlier run into ``out_dir`` completed with the same
    options and the same code is kept, not run again.  When an experiment fails, the others still
    run, the report of those that finished is written with the failure named in it, and
    :class:`ReproduceError` says which experiment failed and why.
    """
    started = time.time()
    os.makedirs(out_dir, exist_ok=True)
    jobs = _default_jobs() if jobs is None else max(1, int(jobs))
    from idapbc.experiments import estimation

    k = 1 if quick else 0
    plan = [("acrobot", acrobot.STAGES), ("disk-on-disk", disk_on_disk.STAGES), ("zoo", zoo.STAGES),
            ("estimation", estimation.STAGES + noise_levels)]
    stages: list[tuple[str, float]] = []
    for name, count in plan + [("report", 1)]:
        stages += [(name, _COST[name][k] / count)] * count
    if noise_levels:
        stages[-2] = ("estimation", 1200.0)  # the noise-level study, the estimation experiment's last stage
    bar = Progress(stages, stream=stream, enabled=progress)
    stamp = _stamp(quick, reading, noise_levels)
    payloads: dict[str, dict] = {}
    failures: list[tuple[str, str]] = []
    todo = []
    for name, count in plan:
        kept = _kept(os.path.join(out_dir, name), stamp) if resume else None
        if kept is not None:
            payloads[name] = kept
            bar.skip(name, f"{name}: {count} stage(s)")
        else:
            todo.append(name)

    def finished(name: str, payload: dict | None, exc: BaseException | None) -> None:
        if exc is not None:
            failures.append((name, f"{type(exc).__name__}: {exc}".splitlines()[0][:300]))
            bar.note(f"{name}: FAILED ({failures[-1][1]})")
            return
        assert payload is not None
        payloads[name] = payload
        _complete(os.path.join(out_dir, name), stamp,
                  payload.get("report_markdown") if name == "estimation" else None)

    if jobs == 1 or len(todo) <= 1:
        for name in todo:
            bar.note(f"{name}: running")
            try:
                finished(name, _run_one(name, os.path.join(out_dir, name), quick, reading, noise_levels, bar), None)
            except KeyboardInterrupt:
                raise
            except Exception as exc:  # noqa: BLE001 - reported in the partial report, then raised as one line
                finished(name, None, exc)
    else:
        _run_parallel(todo, out_dir, quick, reading, noise_levels, jobs, bar, finished)
    meta = run_metadata(started, solver=dict(payloads["acrobot"]["metadata"]["solver"]) if "acrobot" in payloads
                        else {}, seeds={"note": "the paper experiments are deterministic"})
    meta["jobs"] = jobs
    failed = failures[0] if failures else None
    md = combined_markdown(payloads.get("acrobot"), payloads.get("disk-on-disk"), meta,
                           estimation=payloads.get("estimation"), zoo_payload=payloads.get("zoo"), failed=failed)
    atomic_write_text(os.path.join(out_dir, "report.md"), md)
    atomic_write_text(os.path.join(out_dir, "report.html"), markdown_to_html(md, out_dir, title="idapbc: reproduction"))
    progress_step(bar, "report")
    summary: dict[str, Any] = {"experiments": [], "metadata": meta, "quick": quick}
    keys = ("id", "short", "statement", "where", "verdict", "horizon", "outcome")
    for name in ("acrobot", "disk-on-disk", "zoo", "estimation"):
        if name not in payloads:
            continue
        claims = payloads[name].get("claims", [])
        summary["experiments"].append(name)
        summary[name] = {"claims": [{k_: c.get(k_) for k_ in keys} for c in claims], "tally": tally(claims)}
    if "disk-on-disk" in payloads:
        summary["disk-on-disk"]["parameter_checks"] = payloads["disk-on-disk"]["parameter_checks"]
    if failures:
        summary["failed"] = [{"experiment": n, "error": e} for n, e in failures]
    write_json(os.path.join(out_dir, "summary.json"), sanitize(summary))
    if failures:
        names = ", ".join(n for n, _ in failures)
        raise ReproduceError(f"the {names} experiment(s) failed ({failures[0][1]}); the report of the experiments "
                             f"that finished is in {os.path.join(out_dir, 'report.html')}; rerun the same command "
                             "to resume from the failed experiment(s)")
    return summary


def _run_parallel(todo, out_dir, quick, reading, noise_levels, jobs, bar, finished) -> None:
    """The experiments of ``todo`` in ``jobs`` worker processes (spawned: JAX is not fork-safe), the
    costliest first; each worker's stage lines reach ``bar`` through a queue."""
    import multiprocessing
    import queue as queue_mod
    import threading
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    order = sorted(todo, key=lambda n: -_COST[n][0])
    with ctx.Manager() as manager:
        q = manager.Queue()
        stop = threading.Event()

        def relay() -> None:
            while not stop.is_set():
                try:
                    name, text = q.get(timeout=0.2)
                except queue_mod.Empty:
                    continue
                except (EOFError, OSError):
                    return
                if text is None:
                    bar.note(f"{name}: running")
                else:
                    bar.step(text, name)

        listener = threading.Thread(target=relay, daemon=True)
        listener.start()
        try:
            with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
                futures = {}
                for name in order:
                    futures[pool.submit(_worker, name, os.path.join(out_dir, name), quick, reading, noise_levels,
                                        q)] = name
                from concurrent.futures import as_completed

                for fut in as_completed(futures):
                    exc = fut.exception()
                    finished(futures[fut], None if exc is not None else fut.result(), exc)
        finally:
            while True:  # the last stage lines before the listener stops
                try:
                    name, text = q.get_nowait()
                except (queue_mod.Empty, EOFError, OSError):
                    break
                if text is not None:
                    bar.step(text, name)
            stop.set()
            listener.join(2)


def _prefix_images(md: str, prefix: str) -> str:
    return re.sub(r"!\[([^\]]*)\]\(([^)]+)\)", lambda m: f"![{m.group(1)}]({prefix}/{m.group(2)})", md)


def combined_markdown(acro: dict | None, disk: dict | None, meta: dict, *, estimation: dict | None = None,
                      zoo_payload: dict | None = None, failed: tuple[str, str] | None = None) -> str:
    """The combined report; an experiment that did not run (``None``) is named as missing, and
    ``failed`` (experiment, error) heads the report when a run stopped early."""
    versions = ", ".join(f"{k} {v}" for k, v in meta["versions"].items())
    solver = solver_prose(meta["solver"]) if meta.get("solver") else "n/a"
    head = [
        "# Reproduction of Ryalat, Laila, ElMoaqet, \"Adaptive IDA-PBC for underactuated mechanical systems\" "
        "(IJCAS 2021)", "",
        "Paper: M. Ryalat, D. S. Laila, H. ElMoaqet, Int. J. Control Autom. Syst. 19 (2021), "
        "[doi:10.1007/s12555-019-1019-z](https://doi.org/10.1007/s12555-019-1019-z).", "",
        "Produced by `idapbc reproduce all`. Every number below comes from the simulations of this run; "
        "every formula used was derived and verified by the library (see the paper notes at the end).", "",
        f"Run: {meta['date_utc']} UTC, wall time {meta['wall_time_s']} s, Python {meta['python']}, "
        f"JAX backend {meta['jax_backend']}; {versions}. Solver: {solver}. "
        "Seeds: none needed (deterministic scenarios).", ""]
    if failed is not None:
        head += [f"**This report is partial: the {failed[0]} experiment failed ({failed[1]}).** The sections below "
                 "are those of the experiments that finished; rerunning the same command resumes from the failed "
                 "experiment.", ""]
    head += ["## Claims at a glance", ""]
    for title, payload in (("Acrobot with friction (§6.2)", acro), ("Disk-on-disk with an uncertain potential (§7.2)",
                                                                     disk),
                           ("Zoo systems (initial states our choice)", zoo_payload)):
        head += [f"### {title}", "", claims_table(payload["claims"]) if payload is not None else "(not run)", ""]
    done = [(name, p) for name, p in (("Acrobot", acro), ("disk-on-disk", disk)) if p is not None]
    if done:
        head += ["Tally (claims only; parameter values such as theta = 0.0477 are checked separately): "
                 + "; ".join(f"{name}: " + ", ".join(f"{v} {k}" for k, v in tally(p["claims"]).items())
                             for name, p in done), ""]
    body = ""
    if acro is not None:
        a_md = re.sub(r"^## (?!Acrobot)", "### ", acrobot.report_markdown(acro).replace("# ", "## ", 1), flags=re.M)
        body += _prefix_images(a_md, "acrobot") + "\n\n"
    if disk is not None:
        d_md = re.sub(r"^## (?!Disk)", "### ", disk_on_disk.report_markdown(disk).replace("# ", "## ", 1), flags=re.M)
        body += _prefix_images(d_md, "disk-on-disk")
    notes = re.sub(r"^# ", "## ", paper_notes(), flags=re.M)
    notes = re.sub(r"^## (?!Paper)", "### ", notes, flags=re.M)
    est_md = ""
    if estimation is not None:  # the estimation experiment's own report section
        est_md = estimation.get("report_markdown") or ""
        if not est_md:
            from idapbc.experiments import estimation as _est  # type: ignore[attr-defined]

            est_md = _est.report_markdown(estimation) if hasattr(_est, "report_markdown") else ""
        est_md = re.sub(r"^# ", "## ", est_md, count=1, flags=re.M)
        est_md = "\n\n" + _prefix_images(re.sub(r"^## (?!Estimation)", "### ", est_md, flags=re.M), "estimation")
    zoo_md = ""
    if zoo_payload is not None:  # the zoo systems, classical IDA-PBC and Prop. 1
        zoo_md = re.sub(r"^## (?!Zoo)", "### ", zoo.report_markdown(zoo_payload).replace("# ", "## ", 1), flags=re.M)
        zoo_md = "\n\n" + _prefix_images(zoo_md, "zoo")
    return "\n".join(head) + "\n" + body + zoo_md + est_md + "\n\n" + notes + "\n"


# --------------------------------------------------------------------------- Markdown -> HTML

_STYLE = (
    "body{font-family:system-ui,sans-serif;max-width:1100px;margin:auto;padding:1em;line-height:1.45}"
    "table{border-collapse:collapse;margin:0.5em 0;font-size:0.85em;display:block;overflow-x:auto}"
    "td,th{border:1px solid #bbb;padding:3px 6px;vertical-align:top}th{background:#eee}"
    "img{max-width:100%;height:auto}code{background:#f4f4f4;overflow-wrap:anywhere}"
    "td:first-child code{white-space:nowrap;overflow-wrap:normal}"
    "pre{overflow-x:auto}nav.toc{background:#f8f8f8;border:1px solid #ddd;padding:0.3em 1em;margin:1em 0}"
    ".verdict{padding:0 0.3em;border-radius:3px;white-space:nowrap}"
    ".v-reproduced{background:#d4edda;color:#155724}.v-not-reproduced{background:#f8d7da;color:#721c24}"
    ".v-partly{background:#fff3cd;color:#856404}.v-other{background:#e2e3e5;color:#383d41}"
    "a.headerlink{visibility:hidden;text-decoration:none;margin-left:0.3em}"
    "h1:hover a.headerlink,h2:hover a.headerlink,h3:hover a.headerlink{visibility:visible}"
)

_MIME = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


def _embed_images(md: str, base_dir: str) -> str:
    """Replace ``![alt](file)`` by the image as a data URI (a self-contained page)."""
    def embed(m: re.Match) -> str:
        alt, rel = m.group(1), m.group(2)
        path = os.path.join(base_dir, rel)
        mime = _MIME.get(os.path.splitext(rel)[1].lower())
        if mime is None or not os.path.exists(path):
            return f"[missing figure {rel}]"
        with open(path, "rb") as fh:
            data = base64.b64encode(fh.read()).decode()
        return f"![{alt}](data:{mime};base64,{data})"

    return re.sub(r"!\[([^\]]*)\]\(([^)\s]+)\)", embed, md)


def _verdict_class(text: str) -> str:
    t = text.strip().lower()
    if t.startswith("not reproduced"):
        return "v-not-reproduced"
    if t.startswith("reproduced"):
        return "v-reproduced"
    if t.startswith("partly"):
        return "v-partly"
    return "v-other"


def markdown_to_html(md: str, base_dir: str, *, title: str) -> str:
    """The report's Markdown as one self-contained HTML page.

    Rendered by Python-Markdown (tables, heading anchors, a contents list); figures are embedded
    as data URIs; bold verdicts in tables (``**reproduced**``...) are colour-coded.
    """
    import markdown

    conv = markdown.Markdown(extensions=["tables", "toc", "sane_lists"],
                             extension_configs={"toc": {"permalink": True, "toc_depth": "2-3"}})
    body = conv.convert(_embed_images(md, base_dir))
    body = re.sub(r"<td><strong>([^<]+)</strong></td>",
                  lambda m: f"<td><strong class='verdict {_verdict_class(m.group(1))}'>{m.group(1)}</strong></td>",
                  body)
    toc = getattr(conv, "toc", "")
    # The contents list goes after the title (the first heading).
    head_end = body.find("</h1>")
    if toc and head_end >= 0:
        head_end += len("</h1>")
        body = body[:head_end] + f"\n<nav class='toc'><strong>Contents</strong>{toc}</nav>\n" + body[head_end:]
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>\n{body}\n</body></html>")
