"""FMU start values as the command line and the regression take them: ``COMPONENT.NAME=VALUE``.

One parser for every command (``simulate``, ``regress``, ``batch``), checked against the interface table before
anything runs, so a misspelt name is refused with the valid ones instead of after a build or a run. Standard
library only (the command line's start-up imports it).
"""

from __future__ import annotations

import difflib
import re

from flexarm_fmu import interface

_SETTING = re.compile(r"\s*(\w+)\.([\w\[\]]+)\s*=\s*(\S+)\s*")


def parse_setting(text: str) -> tuple[str, str, str]:
    """'COMPONENT.NAME=VALUE' as (component, name, value text)."""
    match = _SETTING.fullmatch(text)
    if not match or match.group(1) not in interface.ROLES:
        raise ValueError(f"--set {text!r}: expected COMPONENT.NAME=VALUE with COMPONENT one of "
                         f"{', '.join(interface.ROLES)}, e.g. plant.damping_ratio=0.011")
    return match.group(1), match.group(2), match.group(3)


def settings_from(texts) -> dict:
    """{'plant': {name: value text}, 'controller': {...}} from ``--set`` texts (later wins)."""
    settings = {role: {} for role in interface.ROLES}
    for text in texts or ():
        component, name, value = parse_setting(text)
        settings[component][name] = value
    return settings


def check_names(settings: dict, n_links: int) -> None:
    """Refuse a start value for a variable the component does not have or may not be set (outputs), naming the
    closest valid ones."""
    for component, values in settings.items():
        settable = [v.name for v in interface.variables(component, n_links)
                    if v.signal.causality in ("parameter", "input")]
        for name in values:
            if name not in settable:
                close = difflib.get_close_matches(name, settable, n=3, cutoff=0.6)
                hint = f"did you mean {' or '.join(f'{component}.{c}' for c in close)}?" if close else (
                    f"its parameters and inputs: {', '.join(settable)}")
                raise ValueError(f"--set {component}.{name}: {interface.COMPONENTS[component].model_identifier} "
                                 f"({n_links} links) has no parameter or input {name!r}; {hint}")
