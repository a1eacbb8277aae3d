"""Which tracked people a reconstruction keeps: `--people all|main|N` and `--max-people`."""

from __future__ import annotations


def parse_people_choice(text) -> str | int:
    """'all', 'main' or a positive count N (the N most prominent)."""
    value = str(text).strip().lower()
    if value in ("all", "main"):
        return value
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"--people must be all, main or a positive number, got {text!r}")
    return n


def select_people(tracks: list, choice="all", max_people: int = 8) -> tuple[list, list]:
    """tracks: most prominent first (as the people stage orders them). Returns (kept, warnings)."""
    choice = parse_people_choice(choice)
    if max_people < 1:
        raise ValueError(f"--max-people must be at least 1, got {max_people}")
    ranked = sorted(tracks, key=lambda t: -t.prominence)
    if choice == "main":
        return ranked[:1], []
    wanted = len(ranked) if choice == "all" else choice
    kept = ranked[:min(wanted, max_people)]
    warnings = []
    if wanted > max_people and len(ranked) > max_people:
        left = len(ranked) - max_people
        warnings.append(f"{len(ranked)} people were tracked; the {max_people} most prominent are reconstructed "
                        f"and {left} {'was' if left == 1 else 'were'} left out (--max-people {max_people})")
    return kept, warnings
