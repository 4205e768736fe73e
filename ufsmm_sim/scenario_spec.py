"""Scenario files: YAML -> validated :class:`Scenario` (SI), with file/line/key in errors.

Schema (``schema_version: 1``; lengths in um and angles in degrees in the file, as an
operator writes them; everything is converted to SI on load)::

    schema_version: 1
    name: square_assembly
    description: free text
    robot: 3                      # Table I id
    rig: default                  # or a rig YAML path, relative to the scenario file
    backend: sim                  # sim | rig
    seed: 0
    duration_s: 60                # hard limit of simulated / rig time
    threshold_uN: 3.0             # force guiding threshold
    threshold_axis: magnitude     # magnitude | y  (y: the robot's push axis only)
    start_pose: {x_um: 0, y_um: -1500, theta_deg: 0}
    parts:                        # SU-8 micro-parts (shape: square | rectangle | disk | polygon)
                                  # size_um is a list: [side] (square), [diameter] (disk),
                                  # [width, height] (rectangle); polygon: vertices_um
      - {name: A, shape: square, size_um: [150], thickness_um: 70,
         pose: {x_um: -900, y_um: 0, theta_deg: 0}}
      - {name: T, shape: polygon, vertices_um: [[0,0],[200,0],[100,170]], pose: {...}}
    obstacles:                    # fixed boxes glued to the dish
      - {name: wall, size_um: [1000, 100], pose: {x_um: 0, y_um: 1200, theta_deg: 0}}
    tasks:                        # done in order
      - {push: A, to: {x_um: -300, y_um: 1200}, tolerance_um: 50}
      - {press: {x_um: 0, y_um: 1150}, heading_deg: 0, force_uN: 30, repeat: 3}
    controller:
      type: autopilot             # autopilot | scripted
      guiding: true               # force limiting on the tracked force
      commands: teleop.csv        # scripted only: t_s,fx_uN,fy_uN (dish frame)
      travel_speed_um_s: 1500
      push_speed_um_s: 600
      max_pull_uN: 20
    tracker: {type: color}        # color | feature
    camera: {effects: default}    # default | clean
    outputs: {video: true, session: true, session_frames: false}
                                  # session: frames.csv + meta.json of every frame;
                                  # session_frames: also lossless full frames (~2 MB each)

Unknown keys are errors, never ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ufsmm_sim.catalog import Rig, Robot, load_rig, load_robot, robot_ids
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec

UM = 1e-6


@dataclass(frozen=True)
class TaskSpec:
    kind: str  # push | press
    part: str | None = None
    goal_m: tuple[float, float] = (0.0, 0.0)
    tolerance_m: float = 50e-6
    heading_rad: float = 0.0
    force_N: float = 0.0
    repeat: int = 1


@dataclass(frozen=True)
class ControllerSpec:
    """The scenario's ``controller:`` section, validated (SI units; defaults here only).

    Attributes
    ----------
    type : {"autopilot", "scripted"}
    guiding : bool
        Force guiding on the tracked force (the loop's limiter).
    travel_speed_m_s, push_speed_m_s : float
        Autopilot speeds while travelling and pushing, m/s.
    max_pull_N : float
        Largest pull the autopilot asks for, N.
    commands : Path or None
        Scripted only: ``t_s,fx_uN,fy_uN`` file (dish frame).
    """

    type: str = "autopilot"
    guiding: bool = True
    travel_speed_m_s: float = 1.5e-3
    push_speed_m_s: float = 0.6e-3
    max_pull_N: float = 20e-6
    commands: Path | None = None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (SI units).

    ``robot`` and ``rig`` are what the file says (catalog id; rig file path or None for the
    default); ``robot_config`` and ``rig_config`` are them loaded once, at validation, for
    everything that runs the scenario.
    """

    path: Path
    name: str
    description: str
    robot: int
    rig: str | None
    robot_config: Robot
    rig_config: Rig
    backend: str
    seed: int
    duration_s: float
    threshold_N: float
    threshold_axis: str
    start_pose: tuple[float, float, float]
    scene: SceneSpec
    tasks: tuple[TaskSpec, ...]
    controller: ControllerSpec
    tracker: str
    camera_effects: str
    outputs: dict[str, bool]
    raw: dict = field(repr=False, default_factory=dict)


class _Lines:
    """Key path -> line number, from yaml's node tree (for error messages)."""

    def __init__(self, text: str) -> None:
        self.map: dict[tuple, int] = {}
        try:
            node = yaml.compose(text)
        except yaml.YAMLError:
            node = None
        if node is not None:
            self._walk(node, ())

    def _walk(self, node, path) -> None:
        self.map[path] = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                self.map[(*path, k.value)] = k.start_mark.line + 1
                self._walk(v, (*path, k.value))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                self._walk(v, (*path, i))

    def line(self, path) -> int | None:
        path = tuple(path)
        while path not in self.map and path:
            path = path[:-1]
        return self.map.get(path)


class _Checker:
    def __init__(self, file: Path, lines: _Lines) -> None:
        self.file, self.lines = file, lines

    def fail(self, path, msg: str):
        line = self.lines.line(path)
        key = ".".join(str(p) for p in path) or "(top level)"
        where = f"{self.file}:{line}" if line else str(self.file)
        raise ConfigError(f"{where}: {key}: {msg}")

    def mapping(self, d, path, required: set, optional: set = frozenset()) -> dict:
        if not isinstance(d, dict):
            self.fail(path, f"expected a mapping, got {d!r}")
        missing = required - d.keys()
        if missing:
            self.fail(path, f"missing key(s) {sorted(missing)}")
        unknown = d.keys() - required - optional
        if unknown:
            k = sorted(unknown, key=str)[0]
            self.fail((*path, k), f"unknown key {k!r}; allowed here: {sorted(required | optional)}")
        return d

    def number(self, d, key, path, lo=None, hi=None, default=None, integer=False) -> float:
        if key not in d:
            if default is None:
                self.fail(path, f"missing key {key!r}")
            return default
        v = d[key]
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        if ok and integer:
            ok = float(v).is_integer()
        bounds = (
            f"{'' if lo is None else f'>= {lo}'}{' and ' if lo is not None and hi is not None else ''}"
            f"{'' if hi is None else f'<= {hi}'}"
        )
        if not ok or (lo is not None and v < lo) or (hi is not None and v > hi):
            kind = "an integer" if integer else "a finite number"
            self.fail(
                (*path, key), f"value {v!r} is not allowed; expected {kind} {bounds}".rstrip()
            )
        return int(v) if integer else float(v)

    def choice(self, d, key, path, allowed, default=None):
        v = d.get(key, default)
        if v not in allowed:
            self.fail((*path, key), f"value {v!r} is not allowed; expected one of {list(allowed)}")
        return v

    def boolean(self, d, key, path, default: bool) -> bool:
        v = d.get(key, default)
        if not isinstance(v, bool):
            self.fail((*path, key), f"value {v!r} is not allowed; expected true or false")
        return v

    def pose(self, d, path) -> tuple[float, float, float]:
        self.mapping(d, path, {"x_um", "y_um"}, {"theta_deg"})
        return (
            self.number(d, "x_um", path) * UM,
            self.number(d, "y_um", path) * UM,
            math.radians(self.number(d, "theta_deg", path, default=0.0)),
        )

    def point(self, d, path) -> tuple[float, float]:
        self.mapping(d, path, {"x_um", "y_um"})
        return (self.number(d, "x_um", path) * UM, self.number(d, "y_um", path) * UM)

    def string(self, d, key, path, default=None) -> str:
        """A non-empty string (a name); numbers, lists and empty text are refused."""
        v = d.get(key, default)
        if not isinstance(v, str) or not v.strip():
            self.fail((*path, key), f"value {v!r} is not allowed; expected a non-empty string")
        return v

    def sequence(self, d, key, path, what: str) -> list:
        """A YAML list (``parts:``, ``obstacles:``); missing or empty is an empty list."""
        v = d.get(key)
        if v is None:
            return []
        if not isinstance(v, list):
            self.fail((*path, key), f"value {v!r} is not allowed; expected a list of {what}")
        return v

    def lengths(self, d, key, path, names: tuple[str, ...]) -> tuple[float, ...]:
        """A list of ``len(names)`` finite lengths > 0 in um (``size_um: [w, h]``), in m.

        ``names`` say what each value is (``("side_um",)``) for the message; a bare number,
        a string or a list of the wrong length is refused, never read element by element.
        """
        v = d.get(key)
        form = f"[{', '.join(names)}]"
        expect = (
            f"expected a list of {len(names)} finite number(s) > 0 in um, {form}, "
            f"e.g. {key}: [{', '.join(['150'] * len(names))}]"
        )
        if key not in d:
            self.fail(path, f"missing key {key!r}; {expect}")
        if not isinstance(v, list) or len(v) != len(names):
            self.fail((*path, key), f"value {v!r} is not allowed; {expect}")
        for x in v:
            if not _finite_number(x) or not x > 0:
                self.fail((*path, key), f"value {v!r} is not allowed; {expect}")
        return tuple(float(x) * UM for x in v)

    def vertices(self, d, key, path) -> tuple[tuple[float, float], ...]:
        """``vertices_um: [[x, y], ...]``: at least 3 pairs of finite numbers (um), in m."""
        v = d.get(key)
        expect = "expected a list of >= 3 [x_um, y_um] pairs, e.g. [[0, 0], [200, 0], [100, 170]]"
        if key not in d:
            self.fail(path, f"missing key {key!r}; {expect}")
        ok = isinstance(v, list) and len(v) >= 3
        ok = ok and all(
            isinstance(q, list) and len(q) == 2 and all(_finite_number(c) for c in q) for q in v
        )
        if not ok:
            self.fail((*path, key), f"value {v!r} is not allowed; {expect}")
        return tuple((float(a) * UM, float(b) * UM) for a, b in v)


def _finite_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def shipped_scenarios() -> dict[str, Path]:
    """Scenario files shipped with the package: name -> path."""
    from ufsmm_sim.catalog import shipped_dir

    d = shipped_dir("scenarios")
    return {p.name: p for p in sorted(d.glob("*.yaml"))}


def resolve_scenario_path(name: str | Path) -> Path:
    """The scenario file ``name`` names: an existing file as given, else a shipped
    scenario's bare name (``transport`` or ``transport.yaml``, also ``scenarios/transport``).

    Raises
    ------
    ConfigError
        ``name`` is a folder (and no shipped scenario's name), or is found nowhere; the
        message lists the shipped names.
    """
    p = Path(name)
    if p.is_file():
        return p
    shipped = shipped_scenarios()
    key = p.name if p.suffix == ".yaml" else f"{p.name}.yaml"
    if key in shipped and (len(p.parts) == 1 or p.parent.name == "scenarios"):
        return shipped[key]
    allowed = (
        "allowed: a scenario YAML file, or a shipped scenario's name "
        f"({', '.join(n.removesuffix('.yaml') for n in shipped)})"
    )
    if p.is_dir():
        raise ConfigError(f"scenario {str(name)!r} is a folder, not a scenario file; {allowed}")
    raise ConfigError(
        f"scenario {str(name)!r} not found here, nor among the shipped scenarios; {allowed}"
    )


TOP_REQUIRED = {"schema_version", "name", "robot", "threshold_uN", "start_pose", "tasks"}
TOP_OPTIONAL = {
    "description",
    "rig",
    "backend",
    "seed",
    "duration_s",
    "threshold_axis",
    "parts",
    "obstacles",
    "controller",
    "tracker",
    "camera",
    "outputs",
}


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file (see the module docstring for the schema).

    Raises
    ------
    ConfigError
        Naming the file, line, key, the bad value and what is allowed.
    """
    path = resolve_scenario_path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else f"not UTF-8 text ({exc.reason})"
        raise ConfigError(f"{path}: cannot read the scenario file: {why}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark else ""
        # one line: yaml's own text spans several (with a caret drawing)
        what = "; ".join(
            str(x) for x in (getattr(exc, "context", None), getattr(exc, "problem", None)) if x
        )
        raise ConfigError(f"{path}{line}: not valid YAML ({what or exc})") from None
    ck = _Checker(path, _Lines(text))
    ck.mapping(data, (), TOP_REQUIRED, TOP_OPTIONAL)
    if data["schema_version"] != 1:
        ck.fail(("schema_version",), f"value {data['schema_version']!r} is not allowed; expected 1")
    robot = data["robot"]
    if not _finite_number(robot) or robot not in robot_ids():
        ck.fail(("robot",), f"value {robot!r} is not allowed; expected one of {robot_ids()}")
    rig = data.get("rig", "default")
    if not isinstance(rig, str) or not rig.strip():
        ck.fail(("rig",), f"value {rig!r} is not allowed; expected 'default' or a rig file path")
    rig_path = (
        None
        if rig == "default"
        else str((path.parent / rig) if not Path(rig).is_absolute() else Path(rig))
    )
    if rig_path is not None and not Path(rig_path).is_file():
        what = "is a folder" if Path(rig_path).is_dir() else "does not exist"
        ck.fail(("rig",), f"rig file {rig_path} {what}; expected 'default' or a rig file path")
    ck.string(data, "name", ())
    if not isinstance(data.get("description", ""), str):
        ck.fail(("description",), f"value {data['description']!r} is not allowed; expected text")

    parts = []
    names: set[str] = set()
    for i, p in enumerate(ck.sequence(data, "parts", (), "parts")):
        pp = ("parts", i)
        ck.mapping(
            p,
            pp,
            {"name", "shape", "pose"},
            {"size_um", "thickness_um", "vertices_um", "density_kg_m3"},
        )
        name = ck.string(p, "name", pp)
        if name in names:
            ck.fail((*pp, "name"), f"value {name!r} is not allowed; names must be unique")
        names.add(name)
        shape = ck.choice(p, "shape", pp, ("square", "rectangle", "disk", "polygon"))
        if shape == "polygon":
            if "size_um" in p:
                ck.fail((*pp, "size_um"), "a polygon part takes vertices_um, not size_um")
            size, verts = (), ck.vertices(p, "vertices_um", pp)
        else:
            if "vertices_um" in p:
                ck.fail((*pp, "vertices_um"), f"a {shape} part takes size_um, not vertices_um")
            size_names = {
                "square": ("side_um",),
                "rectangle": ("width_um", "height_um"),
                "disk": ("diameter_um",),
            }[shape]
            size, verts = ck.lengths(p, "size_um", pp, size_names), ()
        pose = ck.pose(p["pose"], (*pp, "pose"))
        thickness = ck.number(p, "thickness_um", pp, lo=1, default=70.0) * UM
        density = ck.number(p, "density_kg_m3", pp, lo=1, default=1190.0)
        try:  # PartSpec's own checks (a convex polygon) name the part, not the file
            parts.append(
                PartSpec(
                    name=name,
                    shape=shape,
                    size_m=size,
                    pose=pose,
                    thickness_m=thickness,
                    density_kg_m3=density,
                    vertices_m=verts,
                )
            )
        except ConfigError as exc:
            ck.fail(pp, str(exc))
    obstacles = []
    for i, o in enumerate(ck.sequence(data, "obstacles", (), "obstacles")):
        op = ("obstacles", i)
        ck.mapping(o, op, {"name", "size_um", "pose"}, {"thickness_um"})
        name = ck.string(o, "name", op)
        if name in names:
            ck.fail((*op, "name"), f"value {name!r} is not allowed; names must be unique")
        names.add(name)
        size = ck.lengths(o, "size_um", op, ("width_um", "height_um"))
        pose = ck.pose(o["pose"], (*op, "pose"))
        thickness = ck.number(o, "thickness_um", op, lo=1, default=100.0) * UM
        try:
            obstacles.append(ObstacleSpec(name, size, pose, thickness))
        except ConfigError as exc:
            ck.fail(op, str(exc))
    part_names = {p.name for p in parts}
    tasks = []
    if not isinstance(data["tasks"], list) or not data["tasks"]:
        ck.fail(("tasks",), "expected a non-empty list of tasks")
    for i, t in enumerate(data["tasks"]):
        tp = ("tasks", i)
        if isinstance(t, dict) and "push" in t:
            ck.mapping(t, tp, {"push", "to"}, {"tolerance_um"})
            if not isinstance(t["push"], str) or t["push"] not in part_names:
                ck.fail(
                    (*tp, "push"),
                    f"value {t['push']!r} is not allowed; expected a part name {sorted(part_names)}",
                )
            tasks.append(
                TaskSpec(
                    "push",
                    part=t["push"],
                    goal_m=ck.point(t["to"], (*tp, "to")),
                    tolerance_m=ck.number(t, "tolerance_um", tp, lo=1, default=50.0) * UM,
                )
            )
        elif isinstance(t, dict) and "press" in t:
            ck.mapping(t, tp, {"press", "heading_deg", "force_uN"}, {"repeat"})
            tasks.append(
                TaskSpec(
                    "press",
                    goal_m=ck.point(t["press"], (*tp, "press")),
                    heading_rad=math.radians(ck.number(t, "heading_deg", tp)),
                    force_N=ck.number(t, "force_uN", tp, lo=0.1, hi=500) * UM,
                    repeat=ck.number(t, "repeat", tp, lo=1, hi=20, default=1, integer=True),
                )
            )
        else:
            ck.fail(
                tp,
                f"value {t!r} is not allowed; a task is {{push: PART, to: {{x_um, y_um}}}} or "
                "{press: {x_um, y_um}, heading_deg, force_uN}",
            )

    ctrl = data.get("controller") or {}
    cp = ("controller",)
    ck.mapping(
        ctrl,
        cp,
        set(),
        {"type", "guiding", "commands", "travel_speed_um_s", "push_speed_um_s", "max_pull_uN"},
    )
    d = ControllerSpec()
    ctype = ck.choice(ctrl, "type", cp, ("autopilot", "scripted"), default=d.type)
    commands = None
    if ctype == "scripted":
        if "commands" not in ctrl:
            ck.fail(cp, "a scripted controller needs 'commands: FILE.csv' (t_s,fx_uN,fy_uN)")
        commands = path.parent / str(ctrl["commands"])
        if not commands.is_file():
            ck.fail((*cp, "commands"), f"file {commands} does not exist")
    controller = ControllerSpec(
        type=ctype,
        guiding=ck.boolean(ctrl, "guiding", cp, d.guiding),
        travel_speed_m_s=ck.number(
            ctrl, "travel_speed_um_s", cp, lo=10, hi=20000, default=d.travel_speed_m_s / UM
        )
        * UM,
        push_speed_m_s=ck.number(
            ctrl, "push_speed_um_s", cp, lo=10, hi=20000, default=d.push_speed_m_s / UM
        )
        * UM,
        max_pull_N=ck.number(ctrl, "max_pull_uN", cp, lo=0.5, hi=200, default=d.max_pull_N / UM)
        * UM,
        commands=commands,
    )
    try:
        rig_config = load_rig(rig_path)
    except ConfigError as exc:
        ck.fail(("rig",), str(exc))
    tr = data.get("tracker") or {}
    ck.mapping(tr, ("tracker",), set(), {"type"})
    cam = data.get("camera") or {}
    ck.mapping(cam, ("camera",), set(), {"effects"})
    out = data.get("outputs") or {}
    ck.mapping(out, ("outputs",), set(), {"video", "session", "session_frames"})
    sc = Scenario(
        path=path,
        name=str(data["name"]),
        description=str(data.get("description", "")),
        robot=int(robot),
        rig=rig_path,
        robot_config=load_robot(int(robot)),
        rig_config=rig_config,
        backend=ck.choice(data, "backend", (), ("sim", "rig"), default="sim"),
        seed=ck.number(data, "seed", (), lo=0, default=0, integer=True),
        duration_s=ck.number(data, "duration_s", (), lo=0.1, hi=3600, default=60.0),
        threshold_N=ck.number(data, "threshold_uN", (), lo=0.01, hi=1000) * UM,
        threshold_axis=ck.choice(
            data, "threshold_axis", (), ("magnitude", "y"), default="magnitude"
        ),
        start_pose=ck.pose(data["start_pose"], ("start_pose",)),
        scene=SceneSpec(parts=tuple(parts), obstacles=tuple(obstacles)),
        tasks=tuple(tasks),
        controller=controller,
        tracker=ck.choice(tr, "type", ("tracker",), ("color", "feature"), default="color"),
        camera_effects=ck.choice(
            cam, "effects", ("camera",), ("default", "clean"), default="default"
        ),
        outputs={
            "video": ck.boolean(out, "video", ("outputs",), True),
            "session": ck.boolean(out, "session", ("outputs",), True),
            "session_frames": ck.boolean(out, "session_frames", ("outputs",), False),
        },
        raw=data,
    )
    from ufsmm_sim.scenario_checks import check_geometry

    check_geometry(sc, ck.fail)
    return sc
