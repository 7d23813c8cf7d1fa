"""Who drives which condition on which route, and in which order.

Order of conditions: a balanced Latin square (Williams design). For n conditions the first row is
0, 1, n−1, 2, n−2, …; row r adds r to every entry (mod n). For even n the n rows balance
first-order carry-over (every condition follows every other exactly once); for odd n the n rows
and their mirror images (2n rows) do. Participant p (0-based) takes row p mod rows.

Routes: in block b = p // rows (a full square of participants), the trial at position k drives
route (b + k) mod m. A participant's routes are distinct (k < n ≤ m); over m full blocks every
condition meets every route equally often and every position every route.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Trial:
    participant: int  # 1-based
    position: int  # 1-based order index within the participant's session
    condition: str
    route: str


def balanced_latin_square(n: int) -> list[list[int]]:
    """Rows of condition indices; n rows for even n, 2n for odd n."""
    if n < 1:
        raise ValueError(f"need at least one condition, not {n}")
    first, low, high = [0], 1, n - 1
    while len(first) < n:
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [[(c + r) % n for c in first] for r in range(n)]
    if n % 2 == 1:
        rows += [row[::-1] for row in rows]
    return rows


def assign(participants: int, conditions: list[str], routes: list[str]) -> list[list[Trial]]:
    """Per participant (1-based in `Trial`), the trials in order."""
    if len(routes) < len(conditions):
        raise ValueError(f"{len(conditions)} conditions need at least {len(conditions)} routes, not {len(routes)}")
    square = balanced_latin_square(len(conditions))
    sessions = []
    for p in range(participants):
        row, block = square[p % len(square)], p // len(square)
        sessions.append([
            Trial(p + 1, k + 1, conditions[c], routes[(block + k) % len(routes)]) for k, c in enumerate(row)
        ])
    return sessions
