"""Plugins found through entry points: board and camera URL schemes, rig specs, CLI command groups.

A distribution plugs into mocap-rig by declaring entry points in its own pyproject.toml,
exactly as this one declares its built-in schemes and the simulated rig its ``sim``::

    [project.entry-points."mocap_rig.cameras"]
    flir = "mocap_flir:open_camera"         # open_camera("flir://SERIAL", **kw) -> Camera

    [project.entry-points."mocap_rig.boards"]
    tcp = "mocap_tcp:open_transport"        # open_transport("HOST:PORT", **kw) -> Transport (the URL after tcp://)

    [project.entry-points."mocap_rig.rigs"]
    lab = "mocap_lab:open_rig"              # open_rig("lab:...", **options) -> host_sdk.capture.rig.OpenRig

    [project.entry-points."mocap_rig.commands"]
    export = "mocap_export.cli:add_parser"  # add_parser(subparsers): adds `mocap-rig export ...`

The entry point's name is the URL scheme, the rig spec's head (before ``:``) or the command.
Entry points are read from the installed distributions on every look-up, so a plugin on
``sys.path`` is found without a restart of anything; what they load is cached. Objects can
also be registered at run time (``Registry.register``), which takes precedence.
"""

from __future__ import annotations

import logging
from importlib import metadata
from typing import Any

from firmware_proto.errors import MocapRigError

log = logging.getLogger(__name__)

__all__ = ["PluginError", "Registry", "BOARDS", "CAMERAS", "RIGS", "COMMANDS"]


class PluginError(MocapRigError, ValueError):
    """A plugin that is not installed, or that fails to load; the message names it and what is installed."""


class Registry:
    """The plugins of one entry-point group, by name.

    group: the entry-point group (``mocap_rig.cameras``). what: how a message names one of
    its plugins ("camera scheme").
    """

    def __init__(self, group: str, what: str):
        self.group = group
        self.what = what
        self.registered: dict[str, Any] = {}  # run-time registrations, by name
        self._loaded: dict[tuple[str, str], Any] = {}  # (entry point value, dist) -> object

    def _entry_points(self) -> dict[str, metadata.EntryPoint]:
        found: dict[str, metadata.EntryPoint] = {}
        for ep in metadata.entry_points(group=self.group):
            if ep.name in found and found[ep.name].value != ep.value:
                log.warning("%s %r is declared twice (%s and %s); using the first", self.what, ep.name,
                            found[ep.name].value, ep.value)
                continue
            found.setdefault(ep.name, ep)
        return found

    def names(self) -> list[str]:
        """Every installed or registered name, sorted."""
        return sorted(set(self._entry_points()) | set(self.registered))

    def __contains__(self, name: str) -> bool:
        return name in self.registered or name in self._entry_points()

    def get(self, name: str) -> Any | None:
        """The object registered as name (loading its module on first use), or None if none is."""
        if name in self.registered:
            return self.registered[name]
        ep = self._entry_points().get(name)
        if ep is None:
            return None
        key = (ep.value, getattr(ep.dist, "name", "") if ep.dist is not None else "")
        if key not in self._loaded:
            try:
                self._loaded[key] = ep.load()
            except (ImportError, AttributeError) as exc:
                dist = key[1] or "its distribution"
                raise PluginError(f"{self.what} {name!r} ({ep.value}, from {dist}) cannot be loaded: {exc}; "
                                  f"reinstall {dist}") from exc
        return self._loaded[key]

    def load(self, name: str, hint: str = "") -> Any:
        """Like get, but a PluginError listing what is installed when name is not."""
        obj = self.get(name)
        if obj is None:
            installed = ", ".join(self.names()) or "none"
            raise PluginError(f"unknown {self.what} {name!r}; installed: {installed}" + (f"; {hint}" if hint else ""))
        return obj

    def register(self, name: str, obj: Any) -> None:
        """Add (or replace) a plugin for this process, without an installed distribution."""
        self.registered[name] = obj

    def unregister(self, name: str) -> None:
        self.registered.pop(name, None)


BOARDS = Registry("mocap_rig.boards", "board URL scheme")
CAMERAS = Registry("mocap_rig.cameras", "camera URL scheme")
RIGS = Registry("mocap_rig.rigs", "rig spec")
COMMANDS = Registry("mocap_rig.commands", "command")
