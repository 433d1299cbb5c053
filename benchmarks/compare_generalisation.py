"""Two training settings side by side, from the JSON of two generalisation reports.

    python benchmarks/compare_generalisation.py \
        --base results/generalisation.json --base-name default \
        --new results/generalisation_rc3.json --new-name "robot_collision=3" \
        --out results/generalisation_rc3_vs_default.md

Both files are written by ``benchmarks/generalisation.py`` (one entry per label, one run per
training seed, every cell's SR). For each label in both files and each corridor × team size, the
table gives the mean SR over seeds of each setting, every seed's SR, and the difference; a
difference is marked *separated* only where every seed of one setting is above every seed of the
other (with three seeds a side, the most that can be said without more runs).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path


def cell_sr(entries: list[dict]) -> dict[tuple[str, int], list[float]]:
    """``{(corridor, n): [SR % of each seed's run]}`` of one label's runs."""
    out: dict[tuple[str, int], list[float]] = defaultdict(list)
    for run in entries:
        for cell in run["cells"]:
            out[cell["corridor"], cell["n_robots"]].append(100.0 * cell["sr"])
    return out


def verdict(base: list[float], new: list[float]) -> str:
    if min(new) > max(base):
        return "separated, higher"
    if max(new) < min(base):
        return "separated, lower"
    return "overlapping"


def compare(base: dict, new: dict, base_name: str, new_name: str) -> str:
    labels = [label for label in new if label in base]
    if not labels:
        raise SystemExit(f"no label in both files: base {sorted(base)}, new {sorted(new)}")
    lines = []
    for label in labels:
        b, n = cell_sr(base[label]), cell_sr(new[label])
        seeds_b = [run["seed"] for run in base[label]]
        seeds_n = [run["seed"] for run in new[label]]
        lines += [
            f"## {label}",
            "",
            f"{base_name}: seeds {seeds_b}; {new_name}: seeds {seeds_n}. SR % (each seed's SR).",
            "",
            f"| corridor | n | {base_name} | {new_name} | difference | seeds |",
            "|---|---:|---|---|---:|---|",
        ]
        diffs = []
        for key in sorted(set(b) & set(n)):
            mb, mn = sum(b[key]) / len(b[key]), sum(n[key]) / len(n[key])
            diffs.append(mn - mb)
            lines.append(
                f"| {key[0]} | {key[1]} | {mb:.1f} ({' '.join(f'{x:.0f}' for x in b[key])}) "
                f"| {mn:.1f} ({' '.join(f'{x:.0f}' for x in n[key])}) | {mn - mb:+.1f} "
                f"| {verdict(b[key], n[key])} |"
            )
        up = sum(d > 0 for d in diffs)
        lines += [
            "",
            f"Mean difference over the {len(diffs)} cells: {sum(diffs) / len(diffs):+.1f} points;"
            f" {new_name} higher in {up} of {len(diffs)}.",
            "",
        ]
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", type=Path, required=True)
    p.add_argument("--new", type=Path, required=True)
    p.add_argument("--base-name", default="base")
    p.add_argument("--new-name", default="new")
    p.add_argument("--out", type=Path, help="markdown file (default: print)")
    p.add_argument("--title", default="Two training settings on the test split")
    args = p.parse_args()
    for path in (args.base, args.new):
        if not path.is_file():
            raise SystemExit(f"no such report: {path}")
    base, new = (json.loads(path.read_text()) for path in (args.base, args.new))
    text = f"# {args.title}\n\n" + compare(base, new, args.base_name, args.new_name)
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text)


if __name__ == "__main__":
    main()
