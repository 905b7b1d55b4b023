"""The simulated skin's wiring: the only place in skind that imports ``hal.sim``.

In simulation the skin's frames come from :mod:`hal.sim.emulator` (the firmware stand-in on the
far side of the bus), ray casting in a sensing world whose robot is the body's capsules
(:func:`sensing_proxy`). :func:`simulate_skin` wraps the arm backend in a
:class:`hal.sim.skin_arm.EmulatedSkinArm`, which builds the emulator once the backend is
configured and steps it in ``arm.advance()``: the loop knows nothing of simulation.
``hal.sim`` (and pybullet) is imported only when a simulated skin is configured.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import TYPE_CHECKING

import numpy as np

from hal.interface import ArmBackend
from skind.config import BodyConfig, SkindConfig
from skind.config.skin import SkinConfig
from skind.errors import ConfigError
from skind.model.kinematics import Kinematics
from skind.perception.layout import ResolvedLayout

if TYPE_CHECKING:
    from hal.sim.emulator import EmulatedUnit, SkinEmulator
    from hal.sim.world import ProxyCapsule, SimWorld

__all__ = [
    "emulated_units",
    "emulator_mode",
    "make_emulator",
    "sensing_proxy",
    "simulate_skin",
    "skin_emulator",
]


def emulated_units(resolved: ResolvedLayout, link_index: Mapping[str, int]) -> list[EmulatedUnit]:
    """Build the emulator's units of a layout (imports pybullet; simulation only).

    Args:
        resolved: the layout.
        link_index: pybullet link index per link name (``SimWorld.link_index``).

    Raises:
        ConfigError: a layout link is not in the simulated robot.

    """
    from hal.sim.emulator import EmulatedUnit

    out: list[EmulatedUnit] = []
    for u in resolved.units:
        if u.link not in link_index:
            raise ConfigError(None, "skin", f"link {u.link!r} is not in the simulated robot")
        s = slice(u.first_index, u.first_index + u.n_sensors)
        out.append(
            EmulatedUnit(
                unit_id=u.unit_id,
                bus=u.bus,
                link_index=link_index[u.link],
                mount=u.mount,
                sensor_mounts=resolved.sensor_mount[s],
                sensor_axis=resolved.sensor_axis[s],
                min_range=resolved.min_range[s],
                max_range=resolved.max_range[s],
                resolution=resolved.resolution[s],
                noise_sigma=resolved.noise_sigma[s],
                first_index=u.first_index,
                prox_rate_hz=u.prox_rate_hz,
            )
        )
    return out


def make_emulator(resolved: ResolvedLayout, world: SimWorld, skin: SkinConfig) -> SkinEmulator:
    """Build the emulated skin of a layout in ``world`` (simulation only; imports pybullet).

    Opens one sending ``virtual`` bus per layout bus (timestamps preserved, owned by the
    emulator) with the configuration's seed, rates and fault knobs. Open the skin source first:
    a virtual bus delivers only to buses that exist when a frame is sent.

    Raises:
        ConfigError: a layout link is not in the simulated robot.

    """
    from hal.sim.emulator import SkinEmulator, open_emulator_buses

    units = emulated_units(resolved, world.link_index)
    buses = open_emulator_buses([b.channel for b in resolved.buses])
    return SkinEmulator(
        world,
        units,
        buses,
        imu_rate_hz=skin.rates.imu_rate_hz,
        imu_streaming=skin.rates.imu_streaming,
        status_rate_hz=skin.rates.status_rate_hz,
        seed=skin.seed,
        drop_rate=skin.emulator.drop_rate,
        corrupt_rate=skin.emulator.corrupt_rate,
        owns_buses=True,
        fov=math.radians(skin.emulator.fov_deg),
        fov_rays=skin.emulator.fov_rays,
    )


def sensing_proxy(body: BodyConfig, kin: Kinematics, links: Collection[str]) -> list[ProxyCapsule]:
    """The body capsules as the sensing world's robot proxy, in plain types for hal.

    Each capsule is expressed in the frame of a link the simulated robot has (``links``): its
    own, or else a URDF link frame moved by the same joint. The capsules contain the links'
    collision meshes (``CapsuleConfig.radius``), which the skin emulator relies on to know
    which rays may meet the robot.

    Raises:
        ConfigError: a capsule's frame is not in the model or no simulated link carries it.

    """
    model = kin.model
    out: list[ProxyCapsule] = []
    for i, cap in enumerate(body.capsules):
        a, b = np.asarray(cap.a, dtype=float), np.asarray(cap.b, dtype=float)
        name = cap.link
        if name not in links:
            if not model.existFrame(name):
                raise ConfigError(None, f"robot.body.capsules[{i}].link", f"{name!r} not found")
            frame = model.frames[model.getFrameId(name)]
            hosts = [
                f for f in model.frames if f.name in links and f.parentJoint == frame.parentJoint
            ]
            if not hosts:
                raise ConfigError(
                    None,
                    f"robot.body.capsules[{i}].link",
                    f"{name!r}: no link of the simulated robot moves with it",
                )
            to_host = hosts[0].placement.inverse() * frame.placement
            R, p = np.asarray(to_host.rotation), np.asarray(to_host.translation)
            a, b, name = R @ a + p, R @ b + p, hosts[0].name
        out.append((name, tuple(a.tolist()), tuple(b.tolist()), float(cap.radius)))
    return out


def emulator_mode(cfg: SkindConfig) -> str:
    """``world``, ``kinematic`` or ``off``: who produces skin frames (see HalConfig)."""
    mode = cfg.hal.skin_emulator
    if mode == "auto":
        return "world" if cfg.hal.backend == "pybullet" else "off"
    return mode


def simulate_skin(
    arm: ArmBackend, cfg: SkindConfig, kin: Kinematics, layout: ResolvedLayout
) -> ArmBackend:
    """``arm`` with the configured emulated skin (:func:`emulator_mode`), or ``arm`` itself.

    ``world`` ray-casts in the arm backend's own world; ``kinematic`` in a kinematic-only world
    whose joints follow the measured state every cycle. Either world gets a sensing world
    (:meth:`hal.sim.world.SimWorld.enable_sensing`) whose robot is :func:`sensing_proxy`: the
    emulator's rays hit primitive shapes only. The emulator is built when the returned arm is
    configured (the pybullet world exists only then).

    Raises (from ``configure``):
        ConfigError: ``world`` with a backend that has no simulated world, or a layout link
            the simulated robot lacks.

    """
    mode = emulator_mode(cfg)
    if mode == "off":
        return arm
    from hal.sim.skin_arm import EmulatedSkinArm

    def attach(world: SimWorld | None) -> SkinEmulator:
        if world is None:
            raise ConfigError(
                None,
                "hal.skin_emulator",
                f"'world' needs a backend with a simulated world; {arm.name!r} has none "
                "(use 'kinematic')",
            )
        if world.sensing is None:
            world.enable_sensing(sensing_proxy(cfg.robot.body, kin, world.link_index))
        return make_emulator(layout, world, cfg.skin)

    return EmulatedSkinArm(arm, attach, kinematic=mode == "kinematic")


def skin_emulator(arm: ArmBackend) -> SkinEmulator | None:
    """The emulated skin ``arm`` carries (built once it is configured), else None."""
    from hal.sim.skin_arm import EmulatedSkinArm

    return arm.emulator if isinstance(arm, EmulatedSkinArm) else None
