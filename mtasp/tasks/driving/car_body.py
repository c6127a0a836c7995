"""The car as a PyBullet body: loading its URDF, driving its motors, reading its state."""

from __future__ import annotations

import functools
import hashlib
import math
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pybullet as pb

from mtasp.tasks.driving.car import CarParams, ackermann_angles, car_urdf


@functools.cache
def _urdf_path(params: CarParams) -> str:
    # PyBullet loads URDF only from disk: write each distinct car once per machine.
    text = car_urdf(params)
    digest = hashlib.sha256(repr(sorted(asdict(params).items())).encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / f"mtasp_car_{digest}.urdf"
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(f".{id(params)}.tmp")
        tmp.write_text(text)
        tmp.replace(path)  # atomic: concurrent processes never read a half-written file
    return str(path)


class Car:
    """One car body in one physics client."""

    def __init__(self, client: int, params: CarParams) -> None:
        self.client = client
        self.params = params
        self.body = pb.loadURDF(_urdf_path(params), [0, 0, params.ride_height], physicsClientId=client)
        names = {pb.getJointInfo(self.body, j, physicsClientId=client)[1].decode(): j
                 for j in range(pb.getNumJoints(self.body, physicsClientId=client))}
        self.steer_joints = (names["steer_left"], names["steer_right"])
        self.drive_joints = (names["rear_left_axle"], names["rear_right_axle"])
        self.free_joints = (names["front_left_axle"], names["front_right_axle"])
        self.joints = tuple(sorted(names.values()))
        for link in (*self.drive_joints, *self.free_joints):
            pb.changeDynamics(self.body, link, lateralFriction=params.wheel_friction, physicsClientId=client)
        pb.changeDynamics(self.body, -1, lateralFriction=params.body_friction, physicsClientId=client)
        for joint in self.free_joints:  # free-rolling front wheels: switch PyBullet's default motor off
            pb.setJointMotorControl2(self.body, joint, pb.VELOCITY_CONTROL, force=0, physicsClientId=client)
        self.apply(0.0, 0.0)

    def apply(self, throttle: float, steering: float) -> None:
        """Set the motor targets for the next control step (PyBullet keeps them until changed)."""
        p, c = self.params, self.client
        wheel_speed = float(throttle) * p.max_speed / p.wheel_radius
        for joint in self.drive_joints:
            pb.setJointMotorControl2(self.body, joint, pb.VELOCITY_CONTROL, targetVelocity=wheel_speed,
                                     force=p.drive_torque, physicsClientId=c)
        for joint, angle in zip(self.steer_joints, ackermann_angles(float(steering), p), strict=True):
            pb.setJointMotorControl2(self.body, joint, pb.POSITION_CONTROL, targetPosition=angle,
                                     force=p.steer_force, maxVelocity=p.steer_speed, physicsClientId=c)

    def place(self, x: float, y: float, yaw: float) -> None:
        """Put the car at rest at (x, y, yaw): wheels on the ground, straight, every velocity zero."""
        c = self.client
        orientation = pb.getQuaternionFromEuler([0.0, 0.0, yaw])
        pb.resetBasePositionAndOrientation(self.body, [x, y, self.params.ride_height], orientation,
                                           physicsClientId=c)
        pb.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        for joint in self.joints:
            pb.resetJointState(self.body, joint, 0.0, 0.0, physicsClientId=c)
        self.apply(0.0, 0.0)

    def state(self) -> np.ndarray:
        """``float64[7]``: x, y, yaw, forward speed, lateral speed, yaw rate, steering angle.

        Speeds are in the car's frame; the steering angle is the mean knuckle angle.
        """
        c = self.client
        position, orientation = pb.getBasePositionAndOrientation(self.body, physicsClientId=c)
        linear, angular = pb.getBaseVelocity(self.body, physicsClientId=c)
        qx, qy, qz, qw = orientation
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
        forward = cos_yaw * linear[0] + sin_yaw * linear[1]
        lateral = -sin_yaw * linear[0] + cos_yaw * linear[1]
        steer = 0.5 * sum(s[0] for s in pb.getJointStates(self.body, self.steer_joints, physicsClientId=c))
        return np.array([position[0], position[1], yaw, forward, lateral, angular[2], steer])
