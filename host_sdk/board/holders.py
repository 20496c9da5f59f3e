"""Who holds a serial port: named in the error a second opener gets (the port is opened exclusively)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["port_holders", "port_in_use_message"]


def port_holders(port: str) -> list[tuple[int, str]]:
    """(pid, command line) of the processes that have port open, from /proc (Linux); [] where unknown."""
    try:
        target = os.path.realpath(port)
        procs = [p for p in Path("/proc").iterdir() if p.name.isdigit()]
    except OSError:
        return []
    found = []
    for proc in procs:
        try:
            if any(os.path.realpath(fd) == target for fd in (proc / "fd").iterdir()):
                cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
                found.append((int(proc.name), cmd))
        except OSError:  # gone, or not ours to look at
            continue
    return found


def port_in_use_message(port: str) -> str:
    """One line: the port is in use, by whom if we can tell, and what to do."""
    holders = port_holders(port)
    who = "; ".join(f"pid {pid} ({cmd[:80]})" for pid, cmd in holders) or "another program"
    return (f"serial port {port} is in use by {who}; one client at a time: stop that program (or wait for "
            "its run to end) and try again")
