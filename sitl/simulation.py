"""The simulation sitl runs: model, autopilot behaviour, sensors and mocap, advanced one step at a time.

Pure of I/O and of the wall clock: the `sitl` process (sitl.main) owns the
deadlines, the sockets and Zenoh, and calls step() once per tick. Simulated
time is tick * dt exactly, so a run at any --speed is the same simulation.
The random streams (gusts, IMU noise, mocap noise/latency/drops, the
accelerometer's noise) come from one seed, split so that changing one never
shifts another.
"""
from __future__ import annotations

import math

import numpy as np

from sitl.accelerometer import Accelerometer
from sitl.autopilot import Autopilot
from sitl.external_nav_monitor import ExternalNavMonitor, TruthHistory
from sitl.guided_target import GuidedTranslator
from sitl.vertical_controller import vertical_controller_of
from sitl.mocap_emulator import MocapEmulator
from sitl.lift_limit import vehicle_too_heavy
from sitl.params import ParamStore, climb_scale, direct_scale, vehicle_params
from sitl.px4_autopilot import Px4Autopilot
from sitl.px4_params import px4_vehicle_params
from sitl.rigid_body import euler_and_rates
from sitl.sensors import STEP_BLOCK as _BLOCK, draw_imu
from sitl.vehicle import Vehicle
from sitl.wind import DrydenWind


def param_table(profile, sysid: int = 1, direct_enabled: bool = False) -> list:
    """The parameters the vehicle serves: PX4's for a PX4 profile (sitl.px4_params), else ArduCopter's names with
    the QBall's own (sitl.params)."""
    if profile.autopilot == "px4":
        return px4_vehicle_params(profile, sysid)
    return vehicle_params(profile, sysid, direct_enabled)


class Simulation:
    def __init__(self, profile, scenario, seed: int = 0, sysid: int = 1, direct_enabled: bool = False,
                 warmup_s: float = 1.0, start_w=(0.0, 0.0, 0.0), start_yaw_rad: float = 0.0, source_id: int = 0):
        # spawn(4)'s first three children are spawn(3)'s: the accelerometer's stream shifts none of the others
        rng_wind, rng_imu, rng_mocap, rng_accel = (np.random.default_rng(s)
                                                   for s in np.random.SeedSequence(seed).spawn(4))
        self.profile = profile
        self.scenario = scenario
        self.vehicle = Vehicle(profile, scenario, position_w=start_w, yaw_rad=start_yaw_rad,
                               ground_z=float(start_w[2]), on_ground=True)
        self.dt = self.vehicle.dt
        self.dt_ns = int(round(self.dt * 1e9))
        self.params = ParamStore(param_table(profile, sysid, direct_enabled))
        ep = self.vehicle.ep
        self.thrust_max_n = 4.0 * ep.rotor_force_max_n
        # An ArduCopter-class autopilot (a [vertical] profile): its climb path and take-off. PX4's rules for a
        # PX4 profile (sitl.px4_autopilot); the QBall's firmware answers as ArduCopter does.
        vertical = vertical_controller_of(profile, ep)
        translator = GuidedTranslator(ep.tilt_max_rad, self.thrust_max_n, vertical)
        self.autopilot = (Px4Autopilot if profile.autopilot == "px4" else Autopilot)(self.params, translator, warmup_s)
        self.dialect = self.autopilot.dialect
        # A vehicle that cannot hold what the scenario makes it carry is refused at arming (sitl.lift_limit):
        # through its climb loop, unless it is an ArduCopter-class one or it flies direct thrust.
        self.autopilot.lift_problem = vehicle_too_heavy(profile, scenario, direct_enabled)
        # Scenario events on the trajectory's clock wait for the flight plan's zero (schedule_events).
        self.events_zero_s: float | None = None
        if scenario.event_clock == "trajectory":
            self.vehicle.dp = scenario.disturbances(profile, events_zero_s=math.inf)
        self.mocap = MocapEmulator(scenario.mocap, rng_mocap, source_id)
        self.truth_history = TruthHistory(self.dt)
        self.external_nav = ExternalNavMonitor(self.truth_history)
        self._wind = DrydenWind(scenario.wind, self.dt, rng_wind)
        self._imu_cfg, self._rng_imu = scenario.imu, rng_imu
        self._wind_block = self._imu_block = None
        self._block_i = _BLOCK
        self.tick = 0
        self.cmd = np.zeros(4)
        self.kind = 0
        self.eta = np.zeros(6)
        euler_and_rates(self.vehicle.x, self.eta)
        # What the autopilot's IMU reads (SCALED_IMU), from the state each step (sitl.accelerometer)
        self.accelerometer = Accelerometer(scenario.imu, self.dt, self.vehicle.plant.gravity_m_s2, rng_accel,
                                           self.vehicle.x[3:6])
        # Set by the process each step, read by telemetry (SYS_STATUS).
        self.bad_inputs = 0
        self.load_permille = 0.0

    def schedule_events(self, zero_s: float) -> bool:
        """Time the scenario's events from simulation time zero_s (the trajectory's zero); once only: the
        first plan fixes them (False, nothing changed, for any later call or a simulation-clock scenario)."""
        if self.scenario.event_clock != "trajectory" or self.events_zero_s is not None or not math.isfinite(zero_s):
            return False
        self.events_zero_s = float(zero_s)
        self.vehicle.dp = self.scenario.disturbances(self.profile, events_zero_s=self.events_zero_s)
        return True

    @property
    def t(self) -> float:
        return self.tick * self.dt

    @property
    def t_ns(self) -> int:
        return self.tick * self.dt_ns

    @property
    def flown(self) -> np.ndarray:
        """The clamped embedded targets of the last step (phi_d, theta_d, zdot_d, psidot_d)."""
        return self.vehicle.scratch.targets

    def climb_scale(self):
        return climb_scale(self.params)

    def direct_scale(self):
        return direct_scale(self.params)

    def step(self) -> None:
        if self._block_i >= _BLOCK:
            self._wind_block = self._wind.series(_BLOCK)
            self._imu_block = draw_imu(self._imu_cfg, self._rng_imu, _BLOCK)
            self._block_i = 0
        i = self._block_i
        self._block_i += 1
        x = self.vehicle.x
        self.kind = self.autopilot.step(self.t, self.dt, self.eta[2], float(x[2]), float(x[5]), self.vehicle.landed,
                                        self.cmd)
        self.vehicle.step(self.cmd, self.kind, self._imu_block[i], self._wind_block[i])
        self.tick += 1
        euler_and_rates(self.vehicle.x, self.eta)
        self.accelerometer.step(self.vehicle.x[3:6], self.eta)
        self.mocap.capture(self.t, self.vehicle.x)
        self.truth_history.record(self.t, self.vehicle.x[0:3], self.eta[2])
