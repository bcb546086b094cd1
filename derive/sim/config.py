"""What every ``type = "..."`` table of a scenario (controller, wind, reference signals) shares."""

from __future__ import annotations

from collections.abc import Mapping

from derive.wording import did_you_mean, shown

__all__ = ["table_type"]


def table_type(cfg: object, where: str, types: Mapping[str, object], what: str = "type") -> str:
    """The checked ``type`` of the TOML table ``cfg``: one of the keys of ``types``.

    Raises
    ------
    ValueError
        Naming ``where`` (``wind``, ``controller``, ``reference.Z``, ...) and the problem: not a
        table, no ``type`` key, or an unknown one (the message lists the known ones).
    """
    if not isinstance(cfg, Mapping):
        raise ValueError(f"{where}: expected a table with a 'type', got {shown(cfg)}")  # noqa: TRY004
    if "type" not in cfg:
        raise ValueError(f"{where}: missing key 'type'; choose one of {', '.join(types)}")
    kind = cfg["type"]
    if kind not in types:
        raise ValueError(f"{where}.type: unknown {what} {shown(kind)}{did_you_mean(kind, types)}; choose one of {', '.join(types)}")
    return kind
