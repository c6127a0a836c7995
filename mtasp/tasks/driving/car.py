"""The car: a small rear-wheel-drive cart with Ackermann steering, built from our own URDF.

The URDF is generated from :class:`CarParams`, so the physics and the analytic footprint used
by the occupancy map share one source of truth. This module is pure (no PyBullet); the body in a
physics client is :class:`mtasp.tasks.driving.car_body.Car`.

Kinematic layout (base frame: x forward, y left, z up; origin at the chassis centre)::

    chassis box  length x width x height, wheels inside its outline (so the footprint is the
                 chassis rectangle)
    rear wheels  continuous joints about y, driven by velocity motors
    front wheels continuous joints about y on steering knuckles (revolute about z)

Actuation: ``throttle`` in [0, 1] sets the rear wheels' target speed ``throttle * max_speed``
under a bounded motor torque, so the car accelerates smoothly and ``throttle = 0`` means no
drive (the motors hold the wheels, i.e. the car brakes to a stop). ``steering`` in
[-0.6, 0.6] rad is the angle of the virtual centre front wheel; each knuckle gets its Ackermann
angle, so the whole range steers (the joint limit, 0.8 rad, is above the inner wheel's angle
at full lock).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class CarParams:
    """Geometry, masses and actuator limits of the car (SI units)."""

    length: float = 1.0
    width: float = 0.5
    height: float = 0.2
    chassis_mass: float = 3.0
    wheel_radius: float = 0.1
    wheel_mass: float = 0.3
    wheelbase: float = 0.7
    track: float = 0.3
    max_steer: float = 0.6          # action bound (rad), the virtual centre wheel
    steer_joint_limit: float = 0.8  # knuckle limit; above the inner wheel's angle at max_steer
    steer_force: float = 20.0       # N m
    steer_speed: float = 6.0        # rad/s, knuckle slew rate
    max_speed: float = 4.0          # m/s at full throttle
    drive_torque: float = 0.8       # N m per rear wheel
    wheel_friction: float = 1.2
    body_friction: float = 0.3      # chassis against walls and boxes

    axle_drop: float = 0.08         # the axles sit this far below the chassis centre

    @property
    def ride_height(self) -> float:
        """Base (chassis centre) height when the wheels rest on the ground."""
        return self.wheel_radius + self.axle_drop

    def half_extents(self) -> tuple[float, float]:
        """Half length and half width of the footprint rectangle."""
        return self.length / 2, self.width / 2


def _inertial(mass: float, ixx: float, iyy: float, izz: float) -> str:
    return (f'<inertial><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial>')


def _wheel_link(name: str, params: CarParams) -> str:
    r, m = params.wheel_radius, params.wheel_mass
    inertia = 0.4 * m * r * r  # solid sphere: the collision shape is a sphere (robust rolling contact)
    # The visual (for PyBullet's GUI and cameras) is a tyre-shaped cylinder about the axle.
    return (f'<link name="{name}">{_inertial(m, inertia, inertia, inertia)}'
            f'<visual><origin rpy="{math.pi / 2} 0 0"/><geometry><cylinder radius="{r}" length="{r / 2}"/>'
            f'</geometry><material name="tyre"><color rgba="0.1 0.1 0.1 1"/></material></visual>'
            f'<collision><geometry><sphere radius="{r}"/></geometry></collision></link>')


def car_urdf(params: CarParams) -> str:
    """The URDF text of the car described by ``params``."""
    p = params
    half_l, half_w = p.half_extents()
    if p.wheelbase / 2 + p.wheel_radius > half_l or p.track / 2 + p.wheel_radius > half_w:
        raise ValueError("wheels must lie inside the chassis outline (the footprint is the chassis)")
    m = p.chassis_mass
    box_inertia = (m / 12 * (p.width ** 2 + p.height ** 2), m / 12 * (p.length ** 2 + p.height ** 2),
                   m / 12 * (p.length ** 2 + p.width ** 2))
    axle_z = -p.axle_drop
    parts = [
        '<?xml version="1.0"?>', '<robot name="mtasp_car">',
        f'<link name="chassis">{_inertial(m, *box_inertia)}'
        f'<visual><geometry><box size="{p.length} {p.width} {p.height}"/></geometry>'
        f'<material name="body"><color rgba="0.8 0.15 0.15 1"/></material></visual>'
        f'<collision><geometry><box size="{p.length} {p.width} {p.height}"/></geometry></collision></link>',
    ]
    knuckle = _inertial(0.05, 1e-4, 1e-4, 1e-4)
    for side, sign in (("left", 1), ("right", -1)):
        y = sign * p.track / 2
        parts += [
            f'<link name="knuckle_{side}">{knuckle}</link>',
            f'<joint name="steer_{side}" type="revolute"><parent link="chassis"/>'
            f'<child link="knuckle_{side}"/><origin xyz="{p.wheelbase / 2} {y} {axle_z}"/>'
            f'<axis xyz="0 0 1"/><limit lower="{-p.steer_joint_limit}" upper="{p.steer_joint_limit}" '
            f'effort="{p.steer_force}" velocity="{p.steer_speed}"/></joint>',
            _wheel_link(f"front_{side}", p),
            f'<joint name="front_{side}_axle" type="continuous"><parent link="knuckle_{side}"/>'
            f'<child link="front_{side}"/><axis xyz="0 1 0"/></joint>',
            _wheel_link(f"rear_{side}", p),
            f'<joint name="rear_{side}_axle" type="continuous"><parent link="chassis"/>'
            f'<child link="rear_{side}"/><origin xyz="{-p.wheelbase / 2} {y} {axle_z}"/>'
            f'<axis xyz="0 1 0"/></joint>',
        ]
    parts.append("</robot>")
    return "\n".join(parts)


def ackermann_angles(steering: float, params: CarParams) -> tuple[float, float]:
    """(left, right) knuckle angles for a centre-wheel steering angle (positive turns left)."""
    if abs(steering) < 1e-9:
        return 0.0, 0.0
    radius = params.wheelbase / math.tan(abs(steering))  # turning radius of the axle centre
    inner = math.atan(params.wheelbase / (radius - params.track / 2))
    outer = math.atan(params.wheelbase / (radius + params.track / 2))
    return (inner, outer) if steering > 0 else (-outer, -inner)
