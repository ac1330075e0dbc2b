"""``fleetbid demo``: the server on SQLite, N simulated robot agents (separate processes) and a
SPEC §2 task generator, with a live line of throughput, mean lead time and late rate.

Ctrl-C stops everything: the generator, the robots (SIGTERM, then SIGKILL after 5 s) and the
server.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import sys
import threading
import time
import urllib.error
import urllib.request
from datetime import UTC, datetime
from typing import Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.robot.controller import RobotConfig, run_robot
from fleetbid.service.settings import Settings, secret
from fleetbid.sim.generator import generate
from fleetbid.sim.types import EnvConfig

log = logging.getLogger("fleetbid.demo")

BATCH = 2000  # tasks drawn per generator episode
RETRY_S = 1.0  # seconds between the generator's tries of a task the server refused
WAIT_NOTE_S = 15.0  # seconds between the generator's lines while the fleet registers


def _http(
    method: str, url: str, body: dict[str, Any] | None = None, token: str | None = None
) -> Any:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    req.add_header("Content-Type", "application/json")
    req.add_header("X-Fleetbid-Client", "fleetbid-demo")  # the server's cross-site guard
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=10) as resp:
        raw = resp.read()
    return json.loads(raw) if raw else None


def _detail(exc: urllib.error.HTTPError) -> str:
    """The ``detail`` of an error answer, on one line (or the reason phrase)."""
    try:
        detail = json.loads(exc.read() or b"null")["detail"]
    except (ValueError, TypeError, KeyError, OSError):
        return str(exc.reason)
    return " ".join(json.dumps(detail)[:200].split())


def task_stream(
    robots: int, per_minute: float, step_s: float, seed: int, grid: tuple[int, int]
) -> Any:
    """SPEC §2 tasks as ``(offset_s, body)`` pairs, episode after episode of ``BATCH`` tasks."""
    rate = per_minute * step_s / 60.0
    offset = 0.0
    episode = 0
    while True:
        cfg = EnvConfig(
            width=grid[0],
            height=grid[1],
            num_agents=robots,
            num_tasks=BATCH,
            arrival_rate=rate,
            initial_tasks=min(robots, BATCH) if episode == 0 else 0,
        )
        inst = generate(cfg, seed, episode)
        last = 0
        for i in range(inst.num_tasks):
            create = int(inst.task_create[i])
            last = create
            yield (
                offset + create * step_s,
                {
                    "start": inst.task_start[i].tolist(),
                    "end": inst.task_end[i].tolist(),
                    "ability": int(inst.task_ability[i]),
                    "slack_s": float(inst.task_deadline[i] - create) * step_s,
                },
            )
        offset += (last + 1) * step_s
        episode += 1


def layout_stream(floor: Any, robots: int, per_minute: float, step_s: float, seed: int) -> Any:
    """Tasks on a floor layout (SPEC §10) as ``(offset_s, body)`` pairs: start and end drawn
    uniformly from the floor's task stations (``floor.starts`` / ``floor.ends``), Poisson
    arrivals at ``per_minute``, and a deadline of the direct travel time plus a slack of 10 to
    40 steps."""
    import numpy as np

    rng = np.random.default_rng(seed)
    ids = [n.id for n in floor.layout.nodes]
    starts, ends = np.asarray(floor.starts), np.asarray(floor.ends)
    rate_s = per_minute / 60.0
    offset = 0.0
    first = robots  # a task for each robot at once, as SPEC §2's initial tasks
    while True:
        a = int(rng.choice(starts))
        b = int(rng.choice(ends))
        travel = int(floor.travel[a, b])
        if a == b or travel >= 1_000_000_000:
            continue
        if first > 0:
            first -= 1
        else:
            offset += float(rng.exponential(1.0 / rate_s))
        slack = travel + int(rng.integers(10, 41))
        yield (offset, {"start": ids[a], "end": ids[b], "ability": 0, "slack_s": slack * step_s})


def layout_rate(floor: Any, robots: int, step_s: float) -> float:
    """SPEC §2's default load 0.8 on a layout, in tasks per minute: ``0.8 A / s̄`` per step,
    ``s̄`` the mean travel of a task and of the empty drive back to a start."""
    import numpy as np

    t = floor.travel
    starts, ends = np.asarray(floor.starts), np.asarray(floor.ends)
    loaded = t[np.ix_(starts, ends)]
    empty = t[np.ix_(ends, starts)]
    mean = float(loaded[loaded < 1_000_000_000].mean() + empty[empty < 1_000_000_000].mean())
    return 0.8 * robots / max(mean, 1.0) * 60.0 / step_s


class Demo:
    def __init__(
        self,
        settings: Settings,
        robots: int,
        per_minute: float | None,
        seed: int,
        speed: float,
        vehicles: int = 0,
    ) -> None:
        if robots < 1:
            raise ConfigError("--robots", f"must be >= 1, got {robots}")
        if per_minute is not None and per_minute < 0:
            raise ConfigError("--tasks-per-minute", f"must be >= 0, got {per_minute}")
        self.settings = settings
        self.robots = robots
        self.vehicles = vehicles  # simulated VDA 5050 vehicles: they register too
        self.seed = seed
        self.speed = speed
        self.stop = threading.Event()
        self.procs: list[multiprocessing.process.BaseProcess] = []
        self.posted = 0
        self.per_minute = per_minute
        self.token: str | None = None  # --auth tokens: the generator's operator token
        self.robot_tokens: dict[str, str] = {}
        self.refused: list[dict[str, Any]] = []  # generated tasks the server refused, kept
        self.retry_at = 0.0  # when the refused tasks are posted again (time.monotonic())

    @property
    def api(self) -> str:
        return f"http://{self.settings.host}:{self.settings.port}"

    def start_robots(
        self,
        command_endpoint: str,
        grid: tuple[int, int],
        cell_size: float,
        homes: list[str] | None = None,
    ) -> None:
        """The robot agents; on a layout at ``homes`` (node ids, in turn), else at SPEC §2's
        random cells."""
        inst = generate(EnvConfig(width=grid[0], height=grid[1], num_agents=self.robots), self.seed)
        ctx = multiprocessing.get_context("spawn")
        server_key = None
        if self.settings.curve_secret_key is not None:  # CURVE links: the agents know the server
            from fleetbid.contracts import curve

            server_key = curve.load_public(self.settings.curve_secret_key, "--curve-secret-key")
        for j in range(self.robots):
            cfg = RobotConfig(
                id=f"amr-{j + 1}",
                server=command_endpoint,
                ability=int(inst.agent_ability[j]),
                position=(float(inst.agent_pos[j, 0]), float(inst.agent_pos[j, 1])),
                speed=self.speed,
                cell_size=cell_size,
                heartbeat_s=min(1.0, self.settings.heartbeat_timeout_s / 4),
                seed=self.seed + j,
                parent_pid=os.getpid(),
                log_level="WARNING",
                token=self.robot_tokens.get(f"amr-{j + 1}"),
                server_key=server_key,
                node=homes[j % len(homes)] if homes else None,
            )
            proc = ctx.Process(target=run_robot, args=(cfg,), name=cfg.id, daemon=False)
            proc.start()
            self.procs.append(proc)

    def start_vda5050(self, settings: Settings, count: int) -> None:
        """``count`` simulated VDA 5050 vehicles in one process (serials ``vda-1`` …)."""
        from fleetbid.robot.vda5050_sim import SimConfig, run_sim

        cfg = SimConfig(
            serial="vda",
            mqtt=settings.mqtt or "mqtt://127.0.0.1:1883",
            user=settings.mqtt_user,
            password=secret(settings.mqtt_password),
            tls=settings.mqtt_tls,
            interface=settings.vda5050_interface,
            map=settings.map,
            layout=settings.layout,
            position=(0, 0),
            speed=self.speed,
            action_s=2.0,
            count=count,
        )
        ctx = multiprocessing.get_context("spawn")
        proc = ctx.Process(target=run_sim, args=(cfg,), name="vda5050-sim", daemon=False)
        proc.start()
        self.procs.append(proc)
        print(
            f"  VDA 5050: {count} simulated vehicles (vda-1 …) on {cfg.mqtt}, "
            f"topics {cfg.interface}/v2/fleetbid/…; status at {self.api}/api/vda5050",
            flush=True,
        )

    def issue_tokens(self, fleet: Any) -> None:
        """``--auth tokens``: an operator token for the generator and the dashboard, and a
        robot token for each agent (stored hashed, as ``fleetbid token create`` does)."""
        from fleetbid.service.auth import OPERATOR, ROBOT, create_token

        with fleet.writing() as s:
            _, self.token = create_token(s, OPERATOR, "demo", None, fleet.auth.pepper, time.time())
            for j in range(self.robots):
                rid = f"amr-{j + 1}"
                _, tok = create_token(s, ROBOT, rid, rid, fleet.auth.pepper, time.time())
                self.robot_tokens[rid] = tok

    def stop_robots(self) -> None:
        for p in self.procs:
            if p.is_alive() and p.pid is not None:
                p.terminate()
        deadline = time.monotonic() + 5
        for p in self.procs:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(1)

    def _wait_for_robots(self) -> bool:
        """Wait until the whole fleet is registered: the robot agents ``amr-1`` … and the
        simulated vehicles (a task no registered robot can do would be refused)."""
        agents = {f"amr-{j + 1}" for j in range(self.robots)}
        fleet = self.robots + self.vehicles
        said = time.monotonic() + WAIT_NOTE_S  # when to say what the generator waits for
        while not self.stop.is_set():
            try:
                robots = _http("GET", f"{self.api}/api/robots", token=self.token)
                ids = {str(r["id"]) for r in robots}
                if agents <= ids and len(ids) >= fleet:
                    return True
                if time.monotonic() > said:
                    log.warning(
                        "generator: waiting for the fleet: %d of %d registered", len(ids), fleet
                    )
                    said = time.monotonic() + WAIT_NOTE_S
            except (urllib.error.URLError, OSError):
                pass
            self.stop.wait(0.2)
        return False

    def _post(self, task: dict[str, Any]) -> str | None:
        """POST one generated task, due ``slack_s`` from now; ``None`` once the server stored
        it, else why it did not."""
        body = {k: v for k, v in task.items() if k != "slack_s"}
        deadline = time.time() + float(task["slack_s"])
        body["deadline"] = datetime.fromtimestamp(deadline, tz=UTC).isoformat()
        try:
            _http("POST", f"{self.api}/api/tasks", body, self.token)
        except urllib.error.HTTPError as exc:
            return f"HTTP {exc.code} {_detail(exc)}"
        except (urllib.error.URLError, OSError) as exc:
            return str(exc)
        self.posted += 1
        return None

    def submit(self, task: dict[str, Any]) -> None:
        """Post a generated task; one the server refuses is kept and posted again every
        :data:`RETRY_S` (:meth:`retry_refused`), so that no generated task is lost."""
        why = self._post(task)
        if why is None:
            return
        if not self.refused:
            self.retry_at = time.monotonic() + RETRY_S
        self.refused.append(task)
        log.warning(
            "generator: POST /api/tasks refused (%s); kept, retrying every %.0f s (%d waiting)",
            why,
            RETRY_S,
            len(self.refused),
        )

    def retry_refused(self) -> None:
        """Post the refused tasks again, oldest first; those still refused wait once more."""
        waiting, self.refused = self.refused, []
        for i, task in enumerate(waiting):
            if self.stop.is_set() or self._post(task) is not None:
                self.refused = waiting[i:] + self.refused
                break
            log.warning("generator: a refused task was posted on retry")
        self.retry_at = time.monotonic() + RETRY_S

    def generator(
        self, step_s: float, grid: tuple[int, int], per_minute: float, floor: Any = None
    ) -> None:
        if per_minute <= 0 or not self._wait_for_robots():
            return
        t0 = time.monotonic()
        if floor is not None:
            stream = layout_stream(floor, self.robots, per_minute, step_s, self.seed)
        else:
            stream = task_stream(self.robots, per_minute, step_s, self.seed, grid)
        for offset, task in stream:
            due = t0 + offset
            while True:
                wake = min(due, self.retry_at) if self.refused else due
                if self.stop.wait(max(0.0, wake - time.monotonic())):
                    return
                if self.refused and time.monotonic() >= self.retry_at:
                    self.retry_refused()
                if time.monotonic() >= due:
                    break
            self.submit(task)

    def live_line(self) -> None:
        tty = sys.stdout.isatty()
        while not self.stop.wait(2.0):
            try:
                m = _http("GET", f"{self.api}/api/metrics", token=self.token)
            except (urllib.error.URLError, OSError):
                continue
            sys.stdout.write(
                ("\r" + live_text(m, self.posted) + "\x1b[K")
                if tty
                else live_text(m, self.posted) + "\n"
            )
            sys.stdout.flush()


def live_text(m: dict[str, Any], posted: int) -> str:
    """The demo's live line from ``GET /api/metrics``."""
    lead, late = m["leadtime_mean"], m["late_rate"]
    lead_s = "—" if lead is None else f"{lead:.1f} steps ({m['leadtime_mean_s']:.0f} s)"
    late_s = "—" if late is None else f"{100 * late:.0f}%"
    return (
        f"posted {posted}  completed {m['completed']}  queued {m['counts']['queued']}  "
        f"throughput {m['throughput_per_min']:.1f}/min  lead time {lead_s}  late {late_s}"
    )


def run_demo(
    settings: Settings,
    robots: int,
    per_minute: float | None,
    seed: int,
    speed: float,
    vda5050: int = 0,
) -> None:
    from fleetbid.service.server import build_server, interrupt_on_sigterm, listen_socket

    logging.basicConfig(
        level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    vehicles = vda5050 if vda5050 > 0 and settings.mqtt else 0
    demo = Demo(settings, robots, per_minute, seed, speed, vehicles)
    sock = listen_socket(settings)  # --port 0: the port it got is the one printed
    demo.settings = settings = settings.model_copy(update={"port": int(sock.getsockname()[1])})
    try:
        fleet, server = build_server(settings)
    except BaseException:
        sock.close()
        raise
    if settings.auth == "tokens":
        demo.issue_tokens(fleet)
    floor = fleet.plan.floor  # a layout (--layout, or the one the database keeps), else None
    rate = per_minute
    if rate is None and floor is not None:
        rate = layout_rate(floor, robots, fleet.step_s)
    elif rate is None:  # SPEC §2 default load 0.8: λ = 0.8 A / s̄ per step
        rate = EnvConfig(width=fleet.world.width, height=fleet.world.height, num_agents=robots).rate
        rate = rate * 60.0 / fleet.step_s
    threads: list[threading.Thread] = []

    def after_start() -> None:
        while not server.started and not demo.stop.is_set():
            time.sleep(0.05)
        if demo.stop.is_set():
            return
        homes = None
        if floor is not None:
            homes = [floor.layout.nodes[int(i)].id for i in floor.homes]
        demo.start_robots(
            fleet.brokers.endpoints["command"], fleet.world.grid, fleet.world.cell_size, homes
        )
        if vehicles:
            demo.start_vda5050(settings, vehicles)
        print(
            f"fleetbid demo: dashboard {demo.api}/  API {demo.api}/api  "
            f"(OpenAPI {demo.api}/docs)\n"
            f"  database {fleet.engine.url.render_as_string(hide_password=True)}  "
            f"robots {robots}  tasks/min {rate:.2f}  step {fleet.step_s:.2f} s  seed {seed}\n"
            + (f"  layout {fleet.plan.map_id} (version {fleet.plan.version})\n" if floor else "")
            + (f"  dashboard token (operator): {demo.token}\n" if demo.token else "")
            + "  Ctrl-C stops everything.",
            flush=True,
        )
        for target, args in (
            (demo.generator, (fleet.step_s, fleet.world.grid, rate, floor)),
            (demo.live_line, ()),
        ):
            t = threading.Thread(target=target, args=args, daemon=True)
            t.start()
            threads.append(t)

    starter = threading.Thread(target=after_start, daemon=True)
    starter.start()
    try:
        with interrupt_on_sigterm():
            server.run(sockets=[sock])
    except KeyboardInterrupt:
        pass
    finally:
        demo.stop.set()
        demo.stop_robots()
        for t in threads:
            t.join(2)
        fleet.stop()
        print("\nfleetbid demo: stopped", flush=True)
