"""The one place a policy name becomes a network: name -> (config presets, constructor).

Ablations and baselines are explicit entries, never strings resolved to code. ``paper`` is each policy's
configuration as published, ``fast`` a faster one where there is one, ``cpu`` one that trains on 2 CPU cores
within the hour, ``tiny`` the test size.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import torch

from formats.errors import ConfigError
from transdex import names
from transdex.models import dp3, privileged, tacdex3d, transdex_policy, vitac3d
from transdex.models.interface import PolicyConfig, PolicyModel
from transdex.models.transdex_policy import TransDexConfig, TransDexPolicy


@dataclass(frozen=True)
class PolicyEntry:
    config_type: type[
        PolicyConfig
    ]  # the config dataclass (for JSON round trips: transdex.config.config_from_dict)
    build: Callable[
        [Any, torch.Generator | None], PolicyModel
    ]  # (config of config_type, generator) -> policy
    presets: dict[str, Callable[[], PolicyConfig]]  # preset name -> config


def _variant(preset: Callable[[], TransDexConfig], **changes: Any) -> Callable[[], TransDexConfig]:
    return lambda: replace(preset(), **changes)


def _transdex_presets(**changes: Any) -> dict[str, Callable[[], TransDexConfig]]:
    return {
        name: _variant(preset, **changes)
        for name, preset in (
            ("paper", transdex_policy.paper),
            ("fast", transdex_policy.fast),
            ("cpu", transdex_policy.cpu),
            ("tiny", transdex_policy.tiny),
        )
    }


POLICIES: dict[str, PolicyEntry] = {  # in the order of names.POLICIES
    "transdex": PolicyEntry(TransDexConfig, TransDexPolicy, _transdex_presets()),
    "transdex_no_pretrain": PolicyEntry(
        TransDexConfig, TransDexPolicy, _transdex_presets(pretrained_encoder=False, freeze_encoder=False)
    ),
    "transdex_no_tactile": PolicyEntry(TransDexConfig, TransDexPolicy, _transdex_presets(use_tactile=False)),
    "transdex_no_diff_pred": PolicyEntry(
        TransDexConfig, TransDexPolicy, _transdex_presets(differentiated=False)
    ),
    "dp3": PolicyEntry(dp3.DP3Config, dp3.DP3Policy, {"paper": dp3.paper, "cpu": dp3.cpu, "tiny": dp3.tiny}),
    "vitac3d": PolicyEntry(
        vitac3d.ViTac3DConfig,
        vitac3d.ViTac3DPolicy,
        {"paper": vitac3d.paper, "cpu": vitac3d.cpu, "tiny": vitac3d.tiny},
    ),
    "tacdex3d_p": PolicyEntry(
        tacdex3d.TacDex3DConfig,
        tacdex3d.TacDex3DPolicy,
        {"paper": tacdex3d.paper, "cpu": tacdex3d.cpu, "tiny": tacdex3d.tiny},
    ),
    # The diagnostic ladder's privileged-state policy (simulated data only), not one of the paper's methods.
    "privileged": PolicyEntry(
        privileged.PrivilegedConfig,
        privileged.PrivilegedPolicy,
        {"cpu": privileged.cpu, "tiny": privileged.tiny},
    ),
}
# The CLI's --policy choices are names.POLICIES (no torch at start-up): the two lists are one.
assert tuple(POLICIES) == names.POLICIES, "registry entries differ from transdex.names.POLICIES"


def policy_entry(name: str) -> PolicyEntry:
    if name not in POLICIES:
        raise ConfigError("policy", f"{name!r}, expected one of {', '.join(POLICIES)}")
    return POLICIES[name]


def policy_config(name: str, preset: str = "paper") -> PolicyConfig:
    """The config of policy ``name`` at ``preset`` (paper, fast, cpu, tiny)."""
    entry = policy_entry(name)
    if preset not in entry.presets:
        raise ConfigError("preset", f"{preset!r} for {name}, expected one of {', '.join(entry.presets)}")
    return entry.presets[preset]()


def build_policy(name: str, config: PolicyConfig, generator: torch.Generator | None = None) -> PolicyModel:
    """Policy ``name`` built from ``config`` (its entry's config type), weights drawn from ``generator``."""
    entry = policy_entry(name)
    if not isinstance(config, entry.config_type):
        raise ConfigError(
            "policy", f"{name} given a {type(config).__name__}, expected {entry.config_type.__name__}"
        )
    return entry.build(config, generator)
