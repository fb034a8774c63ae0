"""Reading a child's output lines when several kinds interleave (the mesh tests and bench)."""

from __future__ import annotations


def wait_line(child, prefix: str, timeout: float) -> str:
    """A line starting with ``prefix`` that the child printed already or prints within
    ``timeout`` (lines of other kinds interleave: the ground station reports as things happen)."""
    for line in child.seen:
        if line.startswith(prefix):
            child.seen.remove(line)
            return line
    line = child.expect(prefix, timeout)
    child.seen.remove(line)
    return line


def forget(child) -> None:
    """Drop every line the child printed so far (read or not): what follows is news."""
    child.forget()
