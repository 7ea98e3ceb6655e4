"""``wandcal bench KIND``: benchmarks printed as tables (never timed assertions in tests).

Each benchmark returns a report ``{"title": str, "machine": str, "tables": [table, ...]}`` where a
table is ``{"title", "columns", "rows", "notes"}``; :func:`format_bench_table` prints it.
"""

from __future__ import annotations

import os
import platform


def machine_description() -> str:
    """One line naming the machine the numbers came from."""
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def run_bench(kind: str, seeds: int | None = None, quick: bool = False, cases: int | None = None,
              seed: int | None = None, sizes: str | None = None, memory: bool = False, peers: bool = False,
              repeat: int | None = None) -> dict:
    """Run benchmark ``kind``: ``paper``, ``detect`` (``memory``: its peak memory on long sessions
    instead), ``scale`` (``sizes``: its rings, e.g. ``"24x5000"``), ``e2e`` (its renders seeded
    ``seed``) or ``fuzz`` (``cases`` per reader under ``seed``); ``repeat``: scale's runs a size
    (medians)."""
    if peers and kind != "scale":
        raise ValueError(f"--peers is an option of `wandcal bench scale`, got bench {kind!r}")
    if repeat is not None and kind != "scale":
        raise ValueError(f"--repeat is an option of `wandcal bench scale`, got bench {kind!r}")
    if memory and kind != "detect":
        raise ValueError(f"--memory is an option of `wandcal bench detect`, got bench {kind!r}")
    if memory:
        from wandcal.bench.detect_memory import run_detect_memory

        return run_detect_memory(quick=quick)
    if kind == "paper":
        from wandcal.bench.paper import run_bench_paper

        return run_bench_paper(seeds=seeds, quick=quick)
    if kind == "detect":
        from wandcal.bench.detect import run_bench_detect

        return run_bench_detect(quick=quick)
    if kind == "e2e":
        from wandcal.bench.e2e import run_bench_e2e

        return run_bench_e2e(quick=quick, seed=seed)
    if kind == "scale":
        from wandcal.bench.scale import run_bench_scale

        return run_bench_scale(quick=quick, sizes=sizes, peers=peers, repeat=1 if repeat is None else repeat)
    if kind == "lens":
        from wandcal.bench.lens import run_bench_lens

        return run_bench_lens(seeds=seeds, quick=quick)
    if kind == "fuzz":
        from wandcal.bench.fuzz import run_bench_fuzz

        return run_bench_fuzz(cases=cases, seed=seed, quick=quick)
    raise ValueError(f"unknown benchmark {kind!r}: try `wandcal bench paper`, `detect`, `scale`, `e2e`, `fuzz` or "
                     "`lens`")


def _cell(v) -> str:
    if isinstance(v, float):
        if v != v:
            return "-"
        return f"{v:.3f}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def format_table(table: dict) -> str:
    """A plain-text table with right-aligned columns, its title above and notes below."""
    cols = table["columns"]
    rows = [[_cell(v) for v in r] for r in table["rows"]]
    widths = [max(len(str(c)), *(len(r[k]) for r in rows)) if rows else len(str(c)) for k, c in enumerate(cols)]
    line = "  ".join(str(c).rjust(w) for c, w in zip(cols, widths))
    out = [table["title"], line, "-" * len(line)]
    out += ["  ".join(v.rjust(w) for v, w in zip(r, widths)) for r in rows]
    out += [f"  {n}" for n in table.get("notes", [])]
    return "\n".join(out)


def format_bench_table(report: dict) -> str:
    """The whole report: title, machine, then every table separated by a blank line."""
    parts = [report["title"], f"machine: {report['machine']}", ""]
    parts += [format_table(t) + "\n" for t in report["tables"]]
    return "\n".join(parts)
