"""Watching a run: Meshcat live over HTTP, and a self-contained HTML replay.

:func:`add_visualization` adds to the run's builder (before ``Build``):

- a ``MeshcatVisualizer`` of the ground-truth scene graph (illustration role: the base,
  the red 'airborne' and green 'ground' balls, the static obstacles), prefix ``truth``;
- a viewer-only copy of the robot with the Panda's visual meshes from the PyPI package
  ``example-robot-data`` (their frames are our URDF's ``panda_linkN`` / ``panda_hand``
  frames), posed from ``truth.state``, prefix ``robot``. Without the package its
  collision capsules are drawn instead. The copy has its own plant and scene graph and
  is never queried for distances;
- :class:`TaskOverlay`: the targets (small spheres) and the EE path trail;
- :class:`PredictedSpheres`: the controller's predicted obstacle positions, faint.

Meshcat is made by :func:`make_meshcat`, outside the builder. A run records every frame
(``Meshcat.StartRecording``) and :meth:`Viewer.write_replay` writes ``Meshcat.StaticHtml()``
after ``PublishRecording()``: one HTML file with the viewer's scripts inlined, which loads
offline.

Meshcat paths: ``/truth``, ``/robot`` (the visualizers), ``/sewb/targets/<k>``,
``/sewb/ee_trail/<k>`` (one segment per trail sample), ``/sewb/predicted/<k>``.
"""

from __future__ import annotations

import dataclasses as dc
import importlib.metadata
import logging
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, DiagramBuilder, EventStatus, LeafSystem, System
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from sewb_drake.errors import ScenarioError
from sewb_drake.model.kinematics import KinematicsEvaluator
from sewb_drake.model.robot import EE_FRAME, NQ, model_path
from sewb_drake.scene.scenario import Scenario

log = logging.getLogger("sewb")

PANDA_MESHES = "cmeel.prefix/share/example-robot-data/robots/panda_description/meshes/visual"
FINGER_Z = 0.0584  # finger joints above the hand frame [m] (franka_description)
FINGER_OPEN = 0.035  # drawn finger opening, each side [m]
TARGET_RGBA = Rgba(0.1, 0.35, 0.95, 0.9)
TRAIL_RGBA = Rgba(0.95, 0.6, 0.05, 1.0)
PREDICTED_RGBA = Rgba(0.9, 0.5, 0.1, 0.25)
CAPSULE_RGBA = "0.85 0.85 0.88 1"
MIN_SEGMENT_M = 1e-4  # a shorter EE step adds no trail segment [m]


@dc.dataclass(frozen=True)
class VisualizationConfig:
    """How a run is shown and recorded."""

    meshcat: bool = False  # serve the scene live over HTTP while the run goes on
    port: int | None = None  # Meshcat's port; None: the first free one in 7000-7099
    host: str = "localhost"  # interface Meshcat binds to (loopback by default)
    realtime_rate: float | None = None  # target realtime rate; None: 1 live, else max speed
    replay: bool = True  # record the run and write replay.html
    trail_rate_hz: float = 10.0  # EE trail samples per simulated second [Hz]
    frame_rate_hz: float = 30.0  # frames per simulated second, live and recorded [Hz]

    def __post_init__(self) -> None:
        if self.port is not None and not 0 < self.port < 65536:
            raise ScenarioError(f"port = {self.port}: expected 1..65535")
        if self.realtime_rate is not None and not self.realtime_rate >= 0:
            raise ScenarioError(f"realtime_rate = {self.realtime_rate}: expected >= 0")
        for name in ("trail_rate_hz", "frame_rate_hz"):
            if not getattr(self, name) > 0:
                raise ScenarioError(f"{name} = {getattr(self, name)}: expected > 0 [Hz]")

    @property
    def enabled(self) -> bool:
        return self.meshcat or self.replay

    def target_realtime_rate(self) -> float:
        """The simulator's target realtime rate (0: as fast as possible)."""
        if self.realtime_rate is not None:
            return self.realtime_rate
        return 1.0 if self.meshcat else 0.0


def make_meshcat(config: VisualizationConfig) -> Meshcat:
    """Starts a Meshcat server on ``config.host`` (and ``config.port`` if given)."""
    params = MeshcatParams()
    params.host = config.host
    params.port = config.port
    params.show_stats_plot = config.meshcat
    meshcat = Meshcat(params)
    if config.meshcat:
        log.info("Meshcat: %s", meshcat.web_url())
    return meshcat


@dc.dataclass
class Viewer:
    """The run's Meshcat and how it was configured; records and writes the replay."""

    meshcat: Meshcat
    config: VisualizationConfig
    robot_meshes: bool  # Panda visual meshes (else collision capsules)

    def start_recording(self) -> None:
        if self.config.replay:
            self.meshcat.StartRecording(frames_per_second=self.config.frame_rate_hz,
                                        set_visualizations_while_recording=self.config.meshcat)

    def finish_recording(self) -> None:
        if self.config.replay:
            self.meshcat.StopRecording()
            self.meshcat.PublishRecording()

    def write_replay(self, path: Path) -> int:
        """Writes the recording as one self-contained HTML file; returns its size [bytes]."""
        html = self.meshcat.StaticHtml()
        path.write_text(html, encoding="utf-8")
        return len(html.encode("utf-8"))


def panda_mesh_dir() -> Path | None:
    """``panda_description/meshes/visual`` of the installed example-robot-data, or None."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return None
    path = Path(str(dist.locate_file(PANDA_MESHES)))
    return path if (path / "link0.dae").exists() else None


def viewer_urdf(urdf: str, mesh_dir: Path | None) -> str:
    """A visual-only copy of the robot URDF for the viewer.

    Collision elements and the base's own visual (the truth scene draws it) are dropped;
    each Panda link gets its mesh from ``mesh_dir``, or, with ``mesh_dir`` None, a visual
    copy of its collision capsules.
    """
    root = ET.fromstring(urdf)
    for link in root.iter("link"):
        name = link.get("name", "")
        collisions = link.findall("collision")
        for child in collisions + link.findall("visual"):
            link.remove(child)
        if not name.startswith("panda_"):
            continue
        if mesh_dir is None:
            for c in collisions:
                _add_capsule_visual(link, c)
            continue
        if name == "panda_hand":
            _add_mesh(link, mesh_dir / "hand.dae")
            _add_mesh(link, mesh_dir / "finger.dae", f"0 {FINGER_OPEN} {FINGER_Z}", "0 0 0")
            _add_mesh(link, mesh_dir / "finger.dae", f"0 {-FINGER_OPEN} {FINGER_Z}",
                      f"0 0 {np.pi}")
        elif (mesh_dir / f"{name[len('panda_'):]}.dae").exists():
            _add_mesh(link, mesh_dir / f"{name[len('panda_'):]}.dae")
    return ET.tostring(root, encoding="unicode")


def _add_mesh(link: ET.Element, path: Path, xyz: str = "0 0 0", rpy: str = "0 0 0") -> None:
    visual = ET.SubElement(link, "visual")
    ET.SubElement(visual, "origin", xyz=xyz, rpy=rpy)
    ET.SubElement(ET.SubElement(visual, "geometry"), "mesh", filename=path.as_uri())


def _add_capsule_visual(link: ET.Element, collision: ET.Element) -> None:
    visual = ET.SubElement(link, "visual")
    for child in collision:
        visual.append(child)
    material = ET.SubElement(visual, "material", name="capsule")
    ET.SubElement(material, "color", rgba=CAPSULE_RGBA)


class TaskOverlay(LeafSystem):
    """Draws the targets once and the EE path as it goes.

    .. pydrake_system::

        name: TaskOverlay
        input_ports:
        - mm.state_measured

    At initialization it clears ``/sewb/targets`` and ``/sewb/ee_trail`` and draws the
    targets; every 1/``rate_hz`` [s] it adds the segment from the last EE sample to the
    current one (``Meshcat.SetLine``). A segment is hidden in the recording until its
    time, so the replay's trail grows with the run. Like Drake's own visualizers, the
    last sample is kept in the system (a side-effect-only publisher), reset on
    initialization.
    """

    def __init__(self, *, meshcat: Meshcat, kinematics: KinematicsEvaluator,
                 targets: list[list[float]], rate_hz: float, recording: bool):
        super().__init__()
        self._meshcat = meshcat
        self._kin = kinematics
        self._targets = [np.asarray(t, float) for t in targets]
        self._recording = recording
        self._state_in = self.DeclareVectorInputPort("mm.state_measured", 2 * NQ)
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(1.0 / rate_hz, 0.0, self._publish)
        self._last: np.ndarray | None = None
        self._segments = 0

    def _initialize(self, context: Context) -> EventStatus:
        self._meshcat.Delete("/sewb/targets")
        self._meshcat.Delete("/sewb/ee_trail")
        for k, p in enumerate(self._targets):
            path = f"/sewb/targets/{k}"
            self._meshcat.SetObject(path, Sphere(0.04), TARGET_RGBA)
            self._meshcat.SetTransform(path, RigidTransform(p))
        self._last, self._segments = None, 0
        return EventStatus.Succeeded()

    def _publish(self, context: Context) -> EventStatus:
        p = self._kin.ee_position(np.array(self._state_in.Eval(context)[:NQ]))
        if self._last is None:
            self._last = p.copy()
            return EventStatus.Succeeded()
        if np.linalg.norm(p - self._last) < MIN_SEGMENT_M:
            return EventStatus.DidNothing()
        path = f"/sewb/ee_trail/{self._segments}"
        self._meshcat.SetLine(path, np.column_stack([self._last, p]), 3.0, TRAIL_RGBA)
        if self._recording:
            self._meshcat.SetProperty(path, "visible", False, 0.0)
            self._meshcat.SetProperty(path, "visible", True, context.get_time())
        self._segments += 1
        self._last = p.copy()
        return EventStatus.Succeeded()


class PredictedSpheres(LeafSystem):
    """Translucent spheres at the controller's predicted obstacle positions.

    .. pydrake_system::

        name: PredictedSpheres
        input_ports:
        - obstacles.position_predicted

    ``radii``: one per obstacle [m]; ``rate_hz``: poses per simulated second [Hz].
    Invalid tracks (parked far below the floor by the predictor) are drawn there, out of
    sight.
    """

    def __init__(self, *, meshcat: Meshcat, radii: list[float], rate_hz: float):
        super().__init__()
        self._meshcat = meshcat
        self._radii = list(radii)
        n = len(self._radii)
        self._p_in = self.DeclareVectorInputPort("obstacles.position_predicted", 3 * n)
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(1.0 / rate_hz, 0.0, self._publish)

    def _initialize(self, context: Context) -> EventStatus:
        self._meshcat.Delete("/sewb/predicted")
        for k, r in enumerate(self._radii):
            self._meshcat.SetObject(f"/sewb/predicted/{k}", Sphere(r), PREDICTED_RGBA)
        return self._publish(context)

    def _publish(self, context: Context) -> EventStatus:
        p = np.asarray(self._p_in.Eval(context)).reshape(-1, 3)
        t = context.get_time()
        for k, p_WO in enumerate(p):
            if np.all(np.isfinite(p_WO)):
                self._meshcat.SetTransform(f"/sewb/predicted/{k}", RigidTransform(p_WO), t)
        return EventStatus.Succeeded()


def add_visualization(builder: DiagramBuilder, *, scenario: Scenario, station: System,
                      controller: System, meshcat: Meshcat,
                      config: VisualizationConfig) -> Viewer:
    """Adds the viewer's systems to ``builder`` (not yet built); see the module docstring.

    ``station`` and ``controller`` are the systems already in ``builder`` (ports
    ``truth.query``, ``truth.state`` and ``obstacles.position_predicted``).
    """
    period = 1.0 / config.frame_rate_hz
    truth_params = MeshcatVisualizerParams()
    truth_params.prefix = "truth"
    truth_params.publish_period = period
    truth_params.role = Role.kIllustration
    MeshcatVisualizer.AddToBuilder(builder, station.GetOutputPort("truth.query"), meshcat,
                                   truth_params)

    mesh_dir = panda_mesh_dir()
    plant, scene_graph = _viewer_robot(scenario, mesh_dir)
    sg = builder.AddNamedSystem("viewer.scene_graph", scene_graph)
    to_pose = builder.AddNamedSystem(
        "viewer.to_pose", MultibodyPositionToGeometryPose(plant, input_multibody_state=True))
    state = station.GetOutputPort("truth.state")  # the robot as it is (sim only)
    builder.Connect(state, to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(), sg.get_source_pose_port(plant.get_source_id()))
    robot_params = MeshcatVisualizerParams()
    robot_params.prefix = "robot"
    robot_params.publish_period = period
    robot_params.role = Role.kIllustration
    MeshcatVisualizer.AddToBuilder(builder, sg.get_query_output_port(), meshcat, robot_params)

    kin = KinematicsEvaluator(plant, plant.GetModelInstanceByName("mobile_panda"),
                              plant.GetFrameByName(EE_FRAME))
    overlay = builder.AddNamedSystem("viewer.task", TaskOverlay(
        meshcat=meshcat, kinematics=kin, targets=scenario.task.targets,
        rate_hz=config.trail_rate_hz, recording=config.replay))
    builder.Connect(state, overlay.GetInputPort("mm.state_measured"))
    if scenario.obstacles:
        predicted = builder.AddNamedSystem("viewer.predicted", PredictedSpheres(
            meshcat=meshcat, radii=[s.radius for s in scenario.obstacles],
            rate_hz=config.frame_rate_hz))
        builder.Connect(controller.GetOutputPort("obstacles.position_predicted"),
                        predicted.GetInputPort("obstacles.position_predicted"))
    _set_camera(meshcat, scenario)
    if mesh_dir is None:
        log.info("example-robot-data not installed: the viewer draws the collision capsules")
    return Viewer(meshcat=meshcat, config=config, robot_meshes=mesh_dir is not None)


def _viewer_robot(scenario: Scenario, mesh_dir: Path | None
                  ) -> tuple[MultibodyPlant, SceneGraph]:
    """A plant + scene graph of the robot with visual geometry only (for the viewer)."""
    plant = MultibodyPlant(time_step=0.0)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    urdf = viewer_urdf(model_path(scenario.robot).read_text(), mesh_dir)
    Parser(plant).AddModelsFromString(urdf, "urdf")
    plant.Finalize()
    return plant, scene_graph


def _set_camera(meshcat: Meshcat, scenario: Scenario) -> None:
    """Looks at the task's area (start, targets, static obstacles) from the -y side."""
    s = scenario.start
    points = [[np.mean(s.x_range), np.mean(s.y_range), 0.0]]
    points += [list(t) for t in scenario.task.targets]
    for o in scenario.static_obstacles:
        centre = getattr(o, "center_xy", None) or getattr(o, "center", [0.0, 0.0])[:2]
        points.append([centre[0], centre[1], 0.0])
    p = np.asarray(points, float)
    lo, hi = p.min(axis=0), p.max(axis=0)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.5])
    extent = max(hi[0] - lo[0], hi[1] - lo[1], 2.0)
    camera = centre + np.array([0.0, -0.45 * extent - 1.0, 0.3 * extent + 1.0])
    meshcat.SetCameraPose(camera, centre)
