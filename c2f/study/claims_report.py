"""The claims table as text (``bench accuracy``'s printout) and as Markdown (the README's table,
generated from the committed study): where the paper says it, its numbers, ours and the verdict."""

from __future__ import annotations

import re

VERDICT_ORDER = ("holds", "does not hold", "inconclusive")


def _interval_text(interval: dict | None, unit: str) -> str:
    if interval is None:
        return "n/a (1 seed)"
    return f"[{interval['low']:+.2f}, {interval['high']:+.2f}]{unit}"


def _counts_text(result: dict) -> str:
    """'4 hold, 1 does not, 2 inconclusive of 7 scenes' from a by-scene result."""
    counts = result["verdict_counts"]
    held, failed, open_ = (counts.get(v, 0) for v in VERDICT_ORDER)
    return f"{held} hold, {failed} do not, {open_} inconclusive of {held + failed + open_} scenes"


def _scaling_text(result: dict) -> str:
    growth, counts = result["runtime_growth_100"], result["scene_counts"]
    ms = " / ".join(f"{result['ms'][str(c)]:.1f}" for c in counts)
    megabytes = " / ".join(f"{result['megabytes'][str(c)]:.2f}" for c in counts)
    return (
        f"{ms} ms and {megabytes} MB at {' / '.join(map(str, counts))} scenes; growth 1 → 100: "
        f"runtime {growth['estimate']:+.1%} [{growth['low']:+.1%}, {growth['high']:+.1%}], size "
        f"{result['size_growth_100']:+.1%}"
    )


def format_claims(rows: list[dict]) -> str:
    """The claims table as text: the paper's words and numbers, our difference with its intervals
    (95 %; 90 % with the margin for parity), per-scene counts, the verdict."""
    lines = [
        "claims of the paper on this benchmark (difference a − b; intervals over test images and over seeds: "
        "95 %, parity claims 90 % against their margin)"
    ]
    for number, row in enumerate(rows, 1):
        lines.append(f"{number}. {row['text']}{'' if row['paper_claim'] else '  [our control]'}")
        lines.append(f"   the paper: {row['source']}")
        lines.append(f"   its numbers: {row['evidence']}")
        if row["key"] == "scaling":
            result = row["results"]["ours"]
            lines.append(f"   ours: {_scaling_text(result)}  → {result['verdict']}")
            continue
        pair = " − ".join(row["labels"]) + ("" if row["b"] is not None else f" − {row['threshold']:g}")
        lines.append(f"   ours: {pair}, {row['statistic']}, {row['scenes']} scenes")
        for protocol, result in row["results"].items():
            unit = row["unit"]
            margin = f"  margin ±{result['margin']:.3f}{unit}" if result.get("margin") is not None else ""
            scenes = f"  per scene: {_counts_text(result)}" if "verdict_counts" in result else ""
            lines.append(
                f"     {protocol:8s} {result['a']:.3f} vs {result['b']:.3f}: {result['estimate']:+.3f}{unit}  images "
                f"{_interval_text(result['image_interval'], unit)}  seeds ({len(result['seeds'])}) "
                f"{_interval_text(result['seed_interval'], unit)}{margin}{scenes}  → {result['verdict']}"
            )
    return "\n".join(lines)


def _result_cell(row: dict, protocol: str) -> str:
    result = row["results"].get(protocol)
    if result is None:
        return "—"
    if row["key"] == "scaling":
        return f"{_scaling_text(result)}: **{result['verdict']}**"
    unit = row["unit"] and f" {row['unit']}".replace(" °", "°")
    image, seed = result["image_interval"], result["seed_interval"]
    seeds = f"seeds [{seed['low']:+.2f}, {seed['high']:+.2f}]" if seed else "1 seed"
    value = (
        f"{result['a']:.1%} (bar {row['threshold']:.0%})" if row["b"] is None else f"{result['estimate']:+.2f}{unit}"
    )
    level = f"{result['confidence']:.0%} "
    extra = f", margin ±{result['margin']:.2f}{unit}" if result.get("margin") is not None else ""
    if "verdict_counts" in result:
        extra += f"; per scene {_counts_text(result)}"
    return (
        f"{value} ({level}intervals: images [{image['low']:+.2f}, {image['high']:+.2f}], {seeds}{extra}): "
        f"**{result['verdict']}**"
    )


def claims_markdown(rows: list[dict]) -> str:
    """The claims table as Markdown (the README's, generated from the committed study)."""
    lines = [
        "| # | the claim tested | where the paper makes it | the paper's numbers | ours, authors' protocol "
        "| ours, image only |",
        "|---|---|---|---|---|---|",
    ]
    for number, row in enumerate(rows, 1):
        text = row["text"] + ("" if row["paper_claim"] else " *(our control, not a claim of the paper)*")
        cells = [
            str(number),
            text,
            row["source"],
            row["evidence"],
            _result_cell(row, "authors"),
            _result_cell(row, "ours"),
        ]
        lines.append("| " + " | ".join(cell.replace("|", "/") for cell in cells) + " |")
    return "\n".join(lines)


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f}"


def cost_markdown(study: dict) -> str:
    """What each row of the study cost, from its runs: seeds, its own and total steps (total: with the
    MS-Transformer it started from), training minutes per seed from each run's log, and the wall time
    of computing the row (training and evaluation; retrieval's two rows are one computation)."""
    lines = [
        "| row | seeds | own steps | total steps | training min per seed | wall min per seed | wall min, all seeds |",
        "|---|---|---|---|---|---|---|",
    ]
    total = 0.0
    for method in study["methods"]:
        runs = study["runs"][method]
        shared = method == "retrieval_interpolated"  # the same computation as the nearest-image row
        wall = 0.0 if shared else sum(run["wall_s"] for run in runs)
        total += wall
        steps = [str(run["steps"]) for run in runs if "steps" in run]
        total_steps = [str(run["total_steps"]) for run in runs if "total_steps" in run]
        cells = [
            study["labels"][method].replace("*", "\\*"),
            ", ".join(str(run["seed"]) for run in runs),
            " / ".join(sorted(set(steps))) or "—",
            " / ".join(sorted(set(total_steps))) or "—",
            " / ".join(_minutes(run["train_s"]) for run in runs),
            "(with the row above)" if shared else " / ".join(_minutes(run["wall_s"]) for run in runs),
            "—" if shared else _minutes(wall),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append(f"| **all rows** | | | | | | **{_minutes(total)}** |")
    return "\n".join(lines)


def _lower(result: dict, unit: str) -> str:
    """A 'negative' claim's verdict in words, with its estimate."""
    words = {"holds": "lower", "does not hold": "higher", "inconclusive": "not measurably different"}
    return f"{words[result['verdict']]} ({result['estimate']:+.2f}{unit})"


def _level(result: dict, unit: str) -> str:
    """An 'equivalent' claim's verdict in words, with its estimate and margin."""
    words = {
        "holds": "level within the margin",
        "does not hold": "apart beyond the margin",
        "inconclusive": "neither shown level nor apart",
    }
    return f"{words[result['verdict']]} ({result['estimate']:+.2f}{unit}, margin ±{result['margin']:.2f}{unit})"


def _both(row: dict, say) -> str:
    unit = f" {row['unit']}" if row["unit"] == "m" else row["unit"]
    results = row["results"]
    return f"{say(results['authors'], unit)} under the authors' protocol and {say(results['ours'], unit)} image only"


def _count(row: dict, protocol: str) -> str:
    result = row["results"][protocol]
    return f"{result['verdict_counts'].get('holds', 0)} of {sum(result['verdict_counts'].values())}"


def in_short(study: dict) -> str:
    """The README's "In short" paragraph: the study's main verdicts in words, generated from its claims
    (a pair "x / y" is the verdict under the authors' protocol / image only)."""
    rows = {row["key"]: row for row in study["claims"]}
    number = {row["key"]: index for index, row in enumerate(study["claims"], 1)}

    def verdicts(key: str) -> str:
        results = rows[key]["results"]
        return f"{results['authors']['verdict']} / {results['ours']['verdict']} (claim {number[key]})"

    position, orientation = rows["init_position_most_scenes"], rows["init_orientation_most_scenes"]
    accuracy = rows["scene_classification"]
    text = [
        f"In short, on seeds {', '.join(map(str, study['seeds']))} of renderer {study['renderer_version']}'s bench "
        "scenes (generated from the committed study; a pair x / y is the verdict under the authors' protocol / "
        "image only). Initialised from MS-Transformer and trained its whole schedule, c2f's average position "
        f"error is {_both(rows['init_position'], _lower)} (claim {number['init_position']}); against the same "
        f"MS-Transformer trained as long it is {_both(rows['init_position_same_budget'], _lower)} (claim "
        f"{number['init_position_same_budget']}).",
        f"Scene by scene its position is lower in {_count(position, 'authors')} / {_count(position, 'ours')} "
        f"scenes and its orientation in {_count(orientation, 'authors')} / {_count(orientation, 'ours')}: the "
        f'paper\'s "in most of the scenes" {verdicts("init_position_most_scenes")} for position and '
        f"{verdicts('init_orientation_most_scenes')} for orientation.",
        "Against one PoseNet-style APR per scene (told the scene; seed 0) its position error is "
        f"{_both(rows['single_scene_position'], _lower)} (claim {number['single_scene_position']}).",
        f"Trained from scratch, c2f and MS-Transformer are {_both(rows['scratch_position_level'], _level)} in "
        f"position (claim {number['scratch_position_level']}, our reading of the tables); in orientation the "
        f"clusters' gain that the text states {verdicts('clusters_orientation')}, the tables' opposite reading "
        f"{verdicts('scratch_orientation_tables')}.",
        "On Table X's settings (seed 0), in large scenes the text's \"k=4 yields the best\" against 2/2 "
        f"{verdicts('outdoor_k4_beats_k2')} and the table's 2/2 best {verdicts('outdoor_k2_beats_k4')}; in small "
        f"scenes one position cluster beating 4/4 {verdicts('indoor_one_cluster_beats_k4')}.",
        f"Scene classification reaches {accuracy['results']['ours']['a']:.1%} "
        f"({accuracy['results']['ours']['verdict']} against the {accuracy['threshold']:.0%} bar); runtime and size "
        f"flat in the number of scenes: {rows['scaling']['results']['ours']['verdict']} (claim {number['scaling']}).",
    ]
    return " ".join(text)


#: The README's parts made from the committed study: marker name → the function that writes it.
README_PARTS = {"cost table": cost_markdown, "claims table": None, "in short": in_short}


def readme_with_study(readme: str, study: dict) -> str:
    """``readme`` with each part between ``<!-- NAME: generated from … -->`` and ``<!-- end of NAME -->``
    made again from ``study`` (the committed accuracy study)."""
    for name, write in README_PARTS.items():
        content = claims_markdown(study["claims"]) if write is None else write(study)
        start = re.search(rf"<!-- {name}: generated from [^\n]* -->\n", readme)
        end = readme.find(f"\n<!-- end of {name} -->")
        if start is None or end < start.end() - 1:
            raise ValueError(f"README: no '<!-- {name}: generated from … -->' … '<!-- end of {name} -->' markers")
        readme = readme[: start.end()] + content + readme[end:]
    return readme
