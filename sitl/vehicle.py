"""The simulated vehicle: rigid body + IMU + embedded controller + mixer, one step at a time.

`vehicle_step` is the compiled step every caller shares (the batch flight, the
live `sitl` process, the tests); `Vehicle` wraps it as an object with its own
state. Inputs are either the embedded controller's targets (phi_d, theta_d,
zdot_d, psidot_d), clamped to the profile's limits, or - for schemes that
bypass the embedded controller - a direct thrust and body torques.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bridge.kernel import kernel
from sitl.embedded_controller import attitude_control, clamp_targets, mix, shape_lean_targets
from sitl.ground import ground_contact
from sitl.rigid_body import N_STATE, euler_and_rates, euler_angles, euler_rates_of, hover_state, rk4_step
from sitl.scenario import external_inputs

TARGETS = 0  # cmd = (phi_d, theta_d, zdot_d, psidot_d) for the embedded controller
DIRECT = 1   # cmd = (F [N], tau_x, tau_y, tau_z [N m]) straight to the mixer
ATTITUDE_THRUST = 2  # cmd = (phi_d, theta_d, F [N], psidot_d): embedded attitude loop, collective thrust given


class VehicleScratch(NamedTuple):
    """Preallocated work arrays (the hot loop allocates nothing)."""

    work: np.ndarray      # (5, 17) RK4 stages
    eta: np.ndarray       # (6,) true Euler angles in 0:3 (the firmware's rates are its gyro's: see vehicle_step)
    eta_meas: np.ndarray  # (6,) the IMU's
    omega: np.ndarray     # (3,) measured body rates
    targets: np.ndarray   # (4,) clamped targets flown
    wrench: np.ndarray    # (4,) F and body torques asked of the rotors
    rotor: np.ndarray     # (4,) normalized rotor inputs
    force_w: np.ndarray   # (3,)
    torque_b: np.ndarray  # (3,)
    # the firmware's one state carried between steps: its shaped roll and pitch targets (input_tc_s)
    shaped: np.ndarray    # (2,)


def new_scratch() -> VehicleScratch:
    return VehicleScratch(np.zeros((5, N_STATE)), np.zeros(6), np.zeros(6), np.zeros(3),
                          np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(3), np.zeros(3), np.zeros(2))


@kernel
def vehicle_step(plant, ep, dp, x, t, cmd, kind, imu_noise, wind_w, dt, substeps, s):
    """Advance the vehicle state x in place from t to t + dt under cmd.

    imu_noise: (7,) angle, gyro and climb-rate noise for this step (sitl.sensors);
    wind_w: (3,) air velocity in W. Returns the plant mass flown [kg].
    """
    euler_angles(x, s.eta)
    return step_from_attitude(plant, ep, dp, x, t, cmd, kind, imu_noise, wind_w, dt, substeps, s)


@kernel
def step_from_attitude(plant, ep, dp, x, t, cmd, kind, imu_noise, wind_w, dt, substeps, s):
    """vehicle_step for a caller that has put x's Euler angles in s.eta[0:3] already (sitl.rigid_body.euler_angles):
    the batch loop needs them before the step, for the autopilot's heading and the log (converting once took
    3 % off a batch flight)."""
    for k in range(3):
        s.eta_meas[k] = s.eta[k] + imu_noise[k]
        s.omega[k] = x[10 + k] + imu_noise[3 + k]
    # The firmware's Euler rates come from its own (noisy) gyro and attitude; its attitude loop uses the same
    # sines and cosines.
    phi, theta = s.eta_meas[0], s.eta_meas[1]
    sphi, cphi, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    s.eta_meas[3], s.eta_meas[4], s.eta_meas[5] = euler_rates_of(sphi, cphi, sth, cth, s.omega[0], s.omega[1],
                                                                 s.omega[2])
    zdot_meas = x[5] + imu_noise[6]
    if kind == TARGETS or kind == ATTITUDE_THRUST:
        for k in range(4):
            s.targets[k] = cmd[k]
        if kind == ATTITUDE_THRUST:
            s.targets[2] = 0.0
        clamp_targets(s.targets, ep)
        shape_lean_targets(ep, s.targets, s.shaped, dt)
        attitude_control(ep, sphi, cphi, sth, cth, s.eta_meas, s.omega, zdot_meas, s.targets, s.wrench)
        if kind == ATTITUDE_THRUST:
            f = cmd[2] if math.isfinite(cmd[2]) else 0.0
            s.wrench[0] = min(4.0 * ep.rotor_force_max_n, max(0.0, f))
    else:
        for k in range(4):
            s.wrench[k] = cmd[k]
    mix(ep, s.wrench, s.rotor)
    mass = external_inputs(dp, t, s.force_w, s.torque_b)
    h = dt / substeps
    for _ in range(substeps):
        rk4_step(x, s.rotor, plant, mass, wind_w, s.force_w, s.torque_b, h, s.work)
    return mass


@kernel
def vehicle_step_on_floor(plant, ep, dp, x, t, cmd, kind, imu_noise, wind_w, dt, substeps, s, ground_z, landed,
                          attitude_known):
    """vehicle_step over a floor at ground_z (sitl.ground): returns whether the vehicle rests on it after the
    step. A vehicle that rested on it before and after keeps its x, y (static friction: resting skids do not
    creep). attitude_known: s.eta[0:3] holds x's Euler angles already (step_from_attitude). The one form of it:
    the live Vehicle and the batch flight both call it."""
    x0, y0 = x[0], x[1]
    if not attitude_known:
        euler_angles(x, s.eta)
    step_from_attitude(plant, ep, dp, x, t, cmd, kind, imu_noise, wind_w, dt, substeps, s)
    now = ground_contact(x, ground_z)
    if landed and now:
        x[0], x[1] = x0, y0
    return now


class Vehicle:
    """A simulated vehicle with its own state; step() advances it by one period.

    With ground_z set there is a floor (sitl.ground): on_ground=True starts the
    vehicle resting on it with its rotors stopped, as the live `sitl` does.
    """

    def __init__(self, profile, scenario, position_w=(0.0, 0.0, 0.0), yaw_rad: float = 0.0,
                 substeps: int = 1, ground_z: float | None = None, on_ground: bool = False):
        self.profile = profile
        self.plant = scenario.plant(profile)
        self.ep = profile.embedded()
        self.dp = scenario.disturbances(profile)
        self.dt = 1.0 / profile.rate_hz
        self.substeps = substeps
        self.x = hover_state(np.asarray(position_w, dtype=float), yaw_rad, self.plant)
        self.ground_z = ground_z
        self.landed = False
        if on_ground:
            if ground_z is None:
                raise ValueError("on_ground needs a ground_z")
            self.x[2] = ground_z
            self.x[13:17] = 0.0
            self.landed = True
        self.t = 0.0
        self.scratch = new_scratch()
        self._quiet = np.zeros(7)
        self._still = np.zeros(3)

    def step(self, cmd, kind: int = TARGETS, imu_noise=None, wind_w=None) -> None:
        inputs = (self.plant, self.ep, self.dp, self.x, self.t, np.asarray(cmd, dtype=float), kind,
                  self._quiet if imu_noise is None else imu_noise, self._still if wind_w is None else wind_w,
                  self.dt, self.substeps, self.scratch)
        if self.ground_z is None:
            vehicle_step(*inputs)
        else:
            self.landed = bool(vehicle_step_on_floor(*inputs, float(self.ground_z), bool(self.landed), False))
        self.t += self.dt

    def euler(self) -> np.ndarray:
        """(phi, theta, psi, dphi, dtheta, dpsi) of the current state."""
        out = np.zeros(6)
        euler_and_rates(self.x, out)
        return out

    @property
    def position(self) -> np.ndarray:
        return self.x[0:3].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:6].copy()
