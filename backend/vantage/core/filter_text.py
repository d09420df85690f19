"""The filter study's figures in words, the same in every place that prints them (the session page's template
follows `vs_leader_text` cell for cell): a signed difference (mm), a row's "vs leader" cell, and the sentence
naming the stops every candidate was scored on. No numpy, OpenCV or database here: the CLI imports it as it
prints a report.
"""

from __future__ import annotations

from collections.abc import Sequence

#: A paired interval of (candidate − leader) criterion, mm: (lower end, upper end), or None when it cannot be formed.
Interval = tuple[float, float] | None


def stops_note(common: Sequence[str] | None, stops: Sequence[str] | None) -> str:
    """The sentence that says which stops every candidate was scored on (`common`, of `stops`); for a study stored
    before they were kept (None), that they are not known and what the table then lacks."""
    if common is None or stops is None:
        return ("The stops compared and each candidate's difference from the leader were not stored with this "
                "study (an earlier version ran it): its marks are the stored ones; re-import the session to see them")
    if not common:
        return f"No stop is common to every compared candidate (of {len(stops)})"
    left = [s for s in stops if s not in set(common)]
    if not left:
        return f"Every compared candidate is scored on all {len(stops)} stops"
    return (f"Every compared candidate is scored on the same {len(common)} of {len(stops)} stops; left out, where "
            f"a compared candidate did not find the board in all its images: {', '.join(left)}")


def signed(value: float, digits: int = 4) -> str:
    """`value` (mm) with its sign and `digits` decimals ("+0.0012", "-0.0008"), never "-0.0000"."""
    text = f"{value:+.{digits}f}"
    return "+" + text[1:] if text.startswith("-") and float(text) == 0 else text


def vs_leader_text(delta_mm: float | None, interval: Interval, draws: int | None, is_leader: bool,
                   behind: str | None = None) -> str:
    """A row's "vs leader" cell: its criterion − the leader's (mm) and the paired interval that decides "within the
    noise" ("+0.0012 (-0.0008 … +0.0031)"); "leader" for the leader, "—" for a candidate not scored or a study
    stored before the difference was kept (`delta_mm` None), and why there is no interval when there is none.
    `behind`: the candidate of smaller criterion already shown worse, for a row whose own interval reaches 0 but
    that is not within the noise because of it ("; below mean×2, shown worse")."""
    if is_leader:
        return "leader"
    if delta_mm is None:
        return "—"
    if interval is None:
        return f"{signed(delta_mm)} (no interval: {draws or 0} paired draws, needs 10)"
    return (f"{signed(delta_mm)} ({signed(interval[0])} … {signed(interval[1])})"
            + (f"; below {behind}, shown worse" if behind else ""))
