"""UAV id lists as a command line writes them (``0-24,30``) and as a log line shows them."""

from __future__ import annotations


def parse_ids(spec: str, n: int | None = None) -> list[int]:
    """``0-24,30,40-41`` → sorted UAV ids (each < n when n is given)."""
    ids: set[int] = set()
    for part in filter(None, spec.replace(" ", "").split(",")):
        lo, _, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise ValueError(
                f"--uav-ids = {spec!r}: {part!r} is not an id or a range a-b"
            ) from None
        if a > b:
            raise ValueError(
                f"--uav-ids = {spec!r}: the range {part!r} runs backwards: write {b}-{a}"
            )
        if a < 0 or (n is not None and b >= n):
            bound = "" if n is None else f" 0-{n - 1}"
            raise ValueError(f"--uav-ids = {spec!r}: {part!r} is outside{bound or ' the ids'}")
        ids.update(range(a, b + 1))
    if not ids:
        raise ValueError(f"--uav-ids = {spec!r} names no UAV")
    return sorted(ids)


def ids_text(ids: list[int]) -> str:
    """``[0, 1, 2]`` → ``0-2``; a list with gaps as it is."""
    return f"{ids[0]}-{ids[-1]}" if ids == list(range(ids[0], ids[-1] + 1)) else str(ids)
