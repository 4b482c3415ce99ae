"""The goals block every benchmark ends with: one line per goal, PASS or FAIL, and the exit code."""
from __future__ import annotations

__all__ = ["print_goals"]


def print_goals(goals: list[tuple[str, str, bool]], title: str = "goals") -> int:
    """Print ``(name, measured value, met)`` rows under ``title``; 0 when every goal is met, else 1."""
    print(title)
    for name, val, ok in goals:
        print(f"   [{'PASS' if ok else 'FAIL'}] {name}: {val}")
    return 0 if all(ok for *_rest, ok in goals) else 1
