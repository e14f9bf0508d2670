"""The bridge service (docs/bridge.md): device drivers → MCL → Zenoh, in one asyncio process.

Lifecycle: start (Zenoh I/O, the wheel source and the lidar under supervision, the estimator
thread) → run → ordered shutdown (motors to cmd_vel 0, lidar 'e', Zenoh undeclared).

One scan's path: the lidar driver calls :meth:`BridgeService._on_scan` on the loop the moment
the revolution's last packet arrived; the odometry pose at the middle of the revolution is read
from :class:`~bridge.service.localizer.OdometryHistory`, with the odometry's twist over the
revolution to deskew it (``estimator.deskew``); the job goes to the estimator thread (a
single-worker executor, so heartbeats and serial reads on the loop never wait for it); the
result is published as ``NS/pose`` and the time from the revolution's last reading (the
sensor's own time, docs/clock.md) to the put is recorded. While no scan arrives for
:data:`LIDAR_DOWN_S`, poses come from odometry alone.

Overload (docs/overload.md): when the estimator or the loop falls behind, whole
revolutions are dropped, oldest first (at most MAX_QUEUED_SCANS wait); a revolution whose
odometry does not cover it, or whose stamps lie in the future, is dropped rather than
localized; the heartbeat and the cmd_vel deadman run in the wheel driver's own task and are
never queued behind a revolution. ``status()["overload"]`` says how far behind the bridge is.

Beside this module: which drivers the configuration names (bridge/service/devices.py), the
estimator it configures (bridge/service/estimator.py) and the NS/status document
(bridge/service/status.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import zenoh

from bridge.config import BridgeConfig
from bridge.logs.record import ServiceRecording
from bridge.net.payloads import CmdVel, InitialPoseCommand, PoseQuality
from bridge.net.security import exposure_warning
from bridge.net.zenoh_io import ZenohIO, ZenohSetupError, zenoh_config
from bridge.service.devices import FATAL_DEVICE_ERRORS, make_lidar, make_wheels
from bridge.service.estimator import build_localizer, build_ray_caster, initialize
from bridge.service.localizer import (
    Localizer,
    OdometryHistory,
    PoseResult,
    RevolutionMotion,
    revolution_motion,
)
from bridge.service.overload import OverloadMonitor
from bridge.service.status import ProblemReporter, service_status
from bridge.service.supervisor import NamedTask, Supervised, TaskSupervisor
from drivers.health import RateEstimator, percentiles
from drivers.lds01 import LDS01Driver
from drivers.lds02 import LDS02Driver
from drivers.samples import OdometrySample
from drivers.scan import Scan
from drivers.tb3_models import TB3Model, model_by_name
from drivers.wheels import WheelSource
from estimator.maps import OccupancyGrid
from estimator.raycast import RayCaster

__all__ = ["FATAL_DEVICE_ERRORS", "LIDAR_DOWN_S", "BridgeService", "PoseEvent", "percentiles"]

log = logging.getLogger(__name__)

MAX_FUTURE_S = 0.05  # a revolution whose first reading is this much after its arrival is mistimed
LIDAR_DOWN_S = 0.6  # three missed LDS-01 revolutions: switch to odometry-only poses
FALLBACK_PERIOD_S = 0.2  # odometry-only poses at the scan rate
MAX_QUEUED_SCANS = 2  # more waiting than this: the estimator is behind, drop the oldest
# A revolution is localized with odometry that covers it: when the newest odometry sample is
# older than its last reading by more than ODOM_GAP_S (two 20 Hz OpenCR periods, so a normal
# run never waits), the estimator waits for the next sample, up to ODOM_WAIT_S after the
# estimator took the revolution, instead of extrapolating the robot's pose across a stalled wheel
# source (a loaded machine can hold the OpenCR poll back for half a second: a burger
# spinning at 2.8 rad/s turns 80° in that time, and a frozen odometry pose would lose it).
# A revolution still not covered after the wait is dropped (counted), never localized.
ODOM_GAP_S = 0.1
ODOM_WAIT_S = 0.3
ODOM_DOWN_S = 1.0  # no odometry for this long: the wheel source is down, nothing to wait for
DEVICE_STOP_S = 5.0  # a device's ordered stop (and its driver's end after it) at most this long


@dataclass(frozen=True, slots=True)
class PoseEvent:
    """A published pose, for in-process listeners (the sim's status line and summary)."""

    result: PoseResult
    seq: int
    latency_ms: float | None  # last reading of the revolution → pose put; None for odometry-only


@dataclass(frozen=True, slots=True)
class _ScanJob:
    scan: Scan
    t_last_byte: float  # the revolution's last reading, in the sensor's time (docs/clock.md)
    stamp: float  # the middle of the revolution: the pose the scan is most representative of
    received: float  # time.monotonic() at the hand-off


class BridgeService:
    """The running bridge. ``await run(stop)`` until ``stop`` is set."""

    def __init__(
        self,
        config: BridgeConfig,
        session: zenoh.Session,
        grid: OccupancyGrid,
        *,
        initial_pose: InitialPoseCommand,
        cmd_vel_refusal: str | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.config = config
        self.session = session
        self.grid = grid
        self.clock = clock
        self.cmd_vel_refusal = cmd_vel_refusal  # why NS/cmd_vel is not obeyed (sim patrol), or None
        self._pending_initial: InitialPoseCommand | None = initial_pose
        self.odometry = OdometryHistory()
        self.localizer: Localizer | None = None
        self._caster: RayCaster | None = None  # built before the devices start (run)
        self.io: ZenohIO | None = None
        self.listeners: list[Callable[[PoseEvent], None]] = []
        self.latencies_ms: deque[float] = deque(maxlen=3000)
        self.update_ms: deque[float] = deque(maxlen=3000)
        # poses per second over 2 s, 0 after 0.5 s without one (drivers/health.py)
        self._pose_rate = RateEstimator(max_look_gap_s=None)
        self._pose_rate.start()
        self.last_pose: PoseResult | None = None
        self.poses_published = 0
        self.scans_dropped = 0
        self.odometry_waits_expired = 0  # revolutions dropped: odometry did not cover them in time
        self.scans_received = 0
        self.overload = OverloadMonitor()  # drops by cause, loop lag, revolutions per second
        self._jobs: asyncio.Queue[_ScanJob] = asyncio.Queue()
        self._busy = False
        self.started = time.monotonic()
        self._last_scan = time.monotonic()
        self._last_particles = 0.0
        self._executor: ThreadPoolExecutor | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._problems = ProblemReporter(config.devices.lidar_model)
        # --record / --record-raw (bridge/logs/record.py); before the drivers open their ports
        rec = config.record
        recording = rec.out is not None or rec.raw is not None
        self.recording = ServiceRecording(rec.out, rec.raw) if recording else None
        if self.recording is not None:
            self.listeners.append(self.recording.pose)
        # the devices (bridge/service/devices.py), each rebuilt by its supervisor after a failure
        wheels = functools.partial(
            make_wheels, config.devices, clock=clock, recording=self.recording,
            on_odometry=self._on_odometry,
        )  # fmt: skip
        lidar = functools.partial(
            make_lidar, config.devices, clock=clock, recording=self.recording,
            on_scan=self._on_scan,
        )  # fmt: skip
        self.wheels: Supervised[WheelSource] = Supervised(
            "wheels", wheels, fatal=FATAL_DEVICE_ERRORS
        )
        self.lidar: Supervised[LDS01Driver | LDS02Driver] = Supervised(
            "lidar", lidar, fatal=FATAL_DEVICE_ERRORS
        )

    @property
    def model(self) -> TB3Model | None:
        """The robot model: forced by the config, else what the wheel source found (address 2)."""
        if self.config.devices.model is not None:
            return model_by_name(self.config.devices.model)
        driver = self.wheels.driver
        return driver.model if driver is not None else None

    # -- callbacks on the loop (drivers, Zenoh) -----------------------------------------------------

    def _on_odometry(self, sample: OdometrySample) -> None:
        self.odometry.add(sample)
        if self.recording is not None:
            self.recording.odometry(sample)
        if self.io is not None:
            self.io.publish_odom(sample.stamp, sample.x, sample.y, sample.yaw, sample.v, sample.w)

    def _on_scan(self, scan: Scan) -> None:
        arrival = self.clock()  # the driver calls us as the revolution's last packet is read
        now = time.monotonic()
        self._last_scan = now
        self.scans_received += 1
        self.overload.revolution(scan.stamp)
        if scan.stamp - arrival > MAX_FUTURE_S:  # its first reading after it arrived: mistimed
            self.overload.drop("mistimed")
            return
        stamp = 0.5 * (scan.stamp + scan.stamp_end)
        if self._jobs.qsize() >= MAX_QUEUED_SCANS:  # behind: shed the oldest revolution
            self._jobs.get_nowait()
            self.scans_dropped += 1
            self.overload.drop("queue_full")
        self._jobs.put_nowait(_ScanJob(scan, scan.stamp_end, stamp, now))
        if self.io is not None and self._loop is not None:
            self._loop.call_soon(
                self.io.publish_scan, scan
            )  # after the hand-off: not on the latency path

    async def _odometry_for(
        self, job: _ScanJob
    ) -> tuple[tuple[float, float, float], RevolutionMotion | None] | None:
        """The odometry pose at the job's stamp and (``estimator.deskew``) the motion during
        its revolution, once odometry covers the revolution (ODOM_GAP_S, ODOM_WAIT_S); None
        (the revolution is dropped, counted) when it still does not after the wait."""
        end = job.scan.stamp_end
        waiting_since = time.monotonic()
        while (latest := self.odometry.latest) is not None and end - latest.stamp > ODOM_GAP_S:
            driver = self.wheels.driver
            if driver is None or not driver.connected or self.clock() - latest.stamp > ODOM_DOWN_S:
                break  # the wheel source is down: nothing to wait for (docs/bridge.md)
            if time.monotonic() - waiting_since > ODOM_WAIT_S:
                self.odometry_waits_expired += 1
                self.overload.drop("stale_odometry")
                return None
            await asyncio.sleep(0.01)
        latest = self.odometry.latest
        odom = self.odometry.at(job.stamp) or (
            (latest.x, latest.y, latest.yaw) if latest else (0.0, 0.0, 0.0)
        )
        if not self.config.estimator.deskew:
            return odom, None
        s = job.scan
        motion = revolution_motion(
            self.odometry, s.stamp, s.stamp_end, s.time_increment, len(s), s.first_beam, job.stamp
        )
        return odom, motion

    def wheels_ready(self) -> bool:
        """The wheel source can take velocity commands now (WheelSource.ready: connected,
        samples flowing, and e.g. the OpenCR has seen our heartbeat; docs/wheel_sources.md)."""
        driver = self.wheels.driver
        return driver is not None and driver.ready

    def set_velocity(self, v: float, w: float) -> None:
        """Command the wheel source; ValueError when it cannot take commands now."""
        driver = self.wheels.driver
        if driver is None or not driver.ready:
            raise ValueError("the wheel source is not connected (or not ready) yet")
        driver.set_velocity(v, w)

    def _on_cmd_vel(self, cmd: CmdVel) -> None:
        if self.cmd_vel_refusal is not None:
            raise ValueError(self.cmd_vel_refusal)
        self.set_velocity(cmd.linear, cmd.angular)

    def _on_initialpose(self, cmd: InitialPoseCommand) -> None:
        if self.localizer is None or self._executor is None:
            self._pending_initial = cmd  # applied when the estimator starts
            return
        future = self._executor.submit(initialize, self.localizer, cmd)
        future.add_done_callback(_log_failure("initial pose"))

    # -- tasks ----------------------------------------------------------------------------------------

    async def _build_ray_caster(self) -> None:
        """Before any device starts (bridge/service/estimator.py), on the estimator thread."""
        assert self._loop is not None and self._executor is not None
        self._caster = await self._loop.run_in_executor(
            self._executor, build_ray_caster, self.grid, self.config
        )

    async def _start_estimator(self) -> Localizer:
        """Wait for the model (the OpenCR tells it), build the localizer on the estimator thread."""
        while (model := self.model) is None:
            await asyncio.sleep(0.1)
        assert self._loop is not None and self._executor is not None
        localizer = await self._loop.run_in_executor(
            self._executor, build_localizer, self.grid, self.config, model, self._caster
        )
        if self._pending_initial is not None:
            await self._loop.run_in_executor(
                self._executor, initialize, localizer, self._pending_initial
            )
            self._pending_initial = None
        self.localizer = localizer
        if self.io is not None:
            self.io.publish_map(self.grid)
        log.info("estimator ready: %s, laser at %+.3f m", model.name, model.lidar_offset_x_m)
        return localizer

    async def _estimator_loop(self) -> None:
        localizer = await self._start_estimator()
        assert self._loop is not None and self._executor is not None
        while True:
            job = await self._jobs.get()
            if not localizer.initialized:
                continue
            now = time.monotonic()
            with_particles = now - self._last_particles >= 1.0 / self.config.estimator.particles_hz
            if with_particles:
                self._last_particles = now
            timed = await self._odometry_for(job)
            if timed is None:
                continue
            odom, motion = timed
            if self.recording is not None:  # what the estimator takes, for an exact replay
                model = self.model
                offset = model.lidar_offset_x_m if model is not None else None
                self.recording.scan(job.scan, job.stamp, odom, offset, motion)
            self._busy = True
            step = functools.partial(
                localizer.scan_update,
                job.stamp,
                odom,
                job.scan.ranges,
                job.scan.angles(),
                motion=motion,
                with_particles=with_particles,
            )
            try:
                result = await self._loop.run_in_executor(self._executor, step)
            finally:
                self._busy = False
            self._publish(result, job.t_last_byte)

    async def _fallback_loop(self) -> None:
        """Odometry-only poses while the lidar is down (docs/bridge.md)."""
        assert self._loop is not None and self._executor is not None
        while True:
            await asyncio.sleep(FALLBACK_PERIOD_S)
            localizer, odom = self.localizer, self.odometry.latest
            lidar_down = time.monotonic() - self._last_scan > LIDAR_DOWN_S
            if not lidar_down or localizer is None or not localizer.initialized or odom is None:
                continue
            if self._busy or not self._jobs.empty():
                continue
            if self.recording is not None:  # it moves the particles: an exact replay needs it
                self.recording.odometry_update(odom.stamp, (odom.x, odom.y, odom.yaw))
            result = await self._loop.run_in_executor(
                self._executor, localizer.odometry_update, odom.stamp, (odom.x, odom.y, odom.yaw)
            )
            if time.monotonic() - self._last_scan > LIDAR_DOWN_S:  # still down after the wait
                self._publish(result, None)

    def _publish(self, result: PoseResult, t_last_byte: float | None) -> None:
        assert self.io is not None
        quality = PoseQuality(result.fit, result.w_ratio, result.lost)
        seq = self.io.publish_pose(
            result.stamp, result.x, result.y, result.yaw, result.covariance, quality
        )
        latency = (self.clock() - t_last_byte) * 1000.0 if t_last_byte is not None else None
        if latency is not None:
            self.latencies_ms.append(latency)
        self.update_ms.append(result.compute_ms)
        self._pose_rate.tick()
        self.last_pose = result
        self.poses_published += 1
        if result.particles is not None and result.weights is not None:
            self.io.publish_particles(result.stamp, result.particles, result.weights)
        event = PoseEvent(result, seq, latency)
        for listener in self.listeners:
            try:
                listener(event)
            except Exception:
                log.exception("pose listener failed")

    async def _status_loop(self) -> None:
        period = 1.0 / self.config.estimator.status_hz
        while True:
            await asyncio.sleep(period)
            doc = self.status()
            self._problems.report(doc["devices"])
            if self.io is not None:
                self.io.publish_status(doc)

    # -- health ---------------------------------------------------------------------------------------

    def pose_rate_hz(self) -> float:
        return self._pose_rate.rate_hz()

    def status(self) -> dict[str, Any]:
        """The NS/status document (bridge/service/status.py)."""
        return service_status(self)

    @property
    def queued_scans(self) -> int:
        """Revolutions waiting for the estimator."""
        return self._jobs.qsize()

    @property
    def ray_caster(self) -> RayCaster | None:
        """The beam model's ray caster, once built (before the devices start)."""
        return self._caster

    # -- lifecycle -------------------------------------------------------------------------------------

    async def run(self, stop: asyncio.Event, tasks: Sequence[NamedTask] = ()) -> None:
        """Run until ``stop`` is set or a task fails, then shut down in order.

        ``tasks`` are the command's own (the sim's patrol, ground truth, status line): they run
        in the same group as the devices and the estimator. Shutdown, on a stop request and on
        a failure alike: those tasks (nothing commands the motors any more), the motors
        (cmd_vel 0), the lidar ('e'), the estimator tasks, Zenoh. The failures (a fatal device
        error, a bug in a task) are raised afterwards as one ExceptionGroup."""
        self._loop = asyncio.get_running_loop()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tb3-estimator")
        self._warn_if_exposed()
        self.io = ZenohIO(
            self.session,
            self.config.namespace,
            loop=self._loop,
            on_cmd_vel=self._on_cmd_vel if self.config.zenoh.cmd_vel else None,
            on_initialpose=self._on_initialpose,
            ros2=self.config.ros2,
        )
        group = TaskSupervisor(expected=FATAL_DEVICE_ERRORS)  # a bug gets its traceback logged
        try:
            await self._build_ray_caster()
            async with group:
                own = [group.start(name, make()) for name, make in tasks]
                devices = [
                    group.start("tb3-wheels", self.wheels.run()),
                    group.start("tb3-lidar", self.lidar.run()),
                ]
                helpers = [
                    group.start("tb3-estimator-loop", self._estimator_loop()),
                    group.start("tb3-fallback", self._fallback_loop()),
                    group.start("tb3-status", self._status_loop()),
                    group.start("tb3-loop-lag", self.overload.run()),
                ]
                await group.wait(stop)
                log.info("shutting down (%s)", "a task failed" if group.failures else "stop")
                await group.cancel(own)
                await self._stop_devices()
                await group.finish(devices, DEVICE_STOP_S)
                await group.cancel(helpers)
        finally:
            self.cmd_vel_refusal = "the bridge is shutting down"
            self.io.close()
            self._executor.shutdown(wait=True, cancel_futures=True)
            if self.recording is not None:
                self.recording.close()
        if group.failures:
            raise ExceptionGroup("the bridge stopped on a failure", group.failures)

    def _warn_if_exposed(self) -> None:
        """Say at start when anyone on the network could drive the robot (docs/security.md)."""
        obeys = self.config.zenoh.cmd_vel and self.cmd_vel_refusal is None
        with contextlib.suppress(ZenohSetupError):  # the session opened: the file was readable
            warning = exposure_warning(zenoh_config(self.config.zenoh), cmd_vel=obeys)
            if warning is not None:
                log.warning("%s", warning)

    async def _stop_devices(self) -> None:
        """Ordered: motors first (cmd_vel 0, as turtlebot3_node does on exit), then the lidar
        ('e'). A device whose stop fails or hangs is logged; the next one is stopped anyway."""
        self.cmd_vel_refusal = "the bridge is shutting down"
        for device, done in ((self.wheels, "cmd_vel 0"), (self.lidar, "'e' sent")):
            try:
                await asyncio.wait_for(device.stop(), DEVICE_STOP_S)
            except TimeoutError:
                log.error("%s: no ordered stop within %.0f s", device.name, DEVICE_STOP_S)
            except Exception as exc:
                log.error("%s: ordered stop failed: %s: %s", device.name, type(exc).__name__, exc)
            else:
                log.info("%s stopped (%s)", device.name, done)


def _log_failure(what: str) -> Callable[[Any], None]:
    def done(future: Any) -> None:
        exc = future.exception()
        if exc is not None:
            log.error("%s failed: %s", what, exc)

    return done
