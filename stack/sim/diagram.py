"""The Drake diagram of the simulated cell (see :mod:`stack.sim.cell` for the picture):
the robot and the part in a discrete MultibodyPlant, an InverseDynamicsController on a
robot-only control plant, effort saturation, and optionally Meshcat."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from stack.errors import ConfigError
from stack.motion.plant import add_environment, filter_self_collision
from stack.motion.plant import add_robot as add_robot_to_plant
from stack.motion.robot import RobotDescription, plant_joints, position_limits
from stack.sim.options import SimOptions


def per_joint(value, n: int, name: str) -> np.ndarray:
    """A gain given once or per joint, as n values >= 0."""
    arr = (
        np.broadcast_to(np.asarray(value, float), (n,)).copy()
        if np.ndim(value) == 0
        else (np.asarray(value, float))
    )
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ConfigError(f"SimOptions.{name}: need one value >= 0 or {n} of them, got {value!r}")
    return arr


@dataclass
class CellDiagram:
    """The built diagram and what the cell needs of it (joints in plant order)."""

    diagram: Any
    plant: Any
    scene_graph: Any
    model: Any
    control_plant: Any
    controller: Any
    joint_names: tuple[str, ...]
    joints: list
    n: int
    lower: np.ndarray
    upper: np.ndarray
    velocity_limits: np.ndarray
    acceleration_limits: np.ndarray
    effort_limits: np.ndarray
    home: np.ndarray
    tcp: Any
    simulator: Any
    meshcat: Any = None
    visualizer: Any = None
    parser_warnings: Any = None


def build_diagram(
    desc: RobotDescription, X_WB, workpiece, opt: SimOptions, time_step_s: float, record: bool
) -> CellDiagram:
    """Plant (robot welded at ``X_WB`` + part), controller, saturation, Meshcat (``record``:
    record a replay)."""
    from pydrake.geometry import (
        Meshcat,
        MeshcatParams,
        MeshcatVisualizer,
        MeshcatVisualizerParams,
    )
    from pydrake.multibody.plant import (
        AddMultibodyPlant,
        MultibodyPlant,
        MultibodyPlantConfig,
    )
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.controllers import InverseDynamicsController
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Saturation

    warnings_seen: list = []

    def add_robot(plant):
        robot = add_robot_to_plant(
            plant, desc, X_WB, actuate=True, effort_scale=opt.effort_limit_scale
        )
        warnings_seen[:] = [robot.parser_warnings]
        return robot.model

    builder = DiagramBuilder()
    config = MultibodyPlantConfig(
        time_step=time_step_s, contact_model="point", discrete_contact_approximation="lagged"
    )
    plant, scene_graph = AddMultibodyPlant(config, builder)
    model = add_robot(plant)
    if opt.unmodelled_payload_kg > 0:
        body = plant.AddRigidBody(
            "unmodelled_payload",
            model,
            SpatialInertia.SolidSphereWithMass(opt.unmodelled_payload_kg, 0.05),
        )
        plant.WeldFrames(plant.GetFrameByName(desc.tcp_frame, model), body.body_frame())
    if workpiece is not None:
        add_environment(
            plant,
            workpiece.mesh,
            workpiece_collision=opt.workpiece_collision,
            workpiece_visual=True,
        )
    plant.Finalize()
    # the planner checks self-collision; the sim only feels the part
    filter_self_collision(plant, scene_graph, model, desc, allowed=False)

    n = plant.num_positions()
    if plant.num_actuated_dofs() != n or plant.num_velocities() != n:
        raise ConfigError(f"{desc.urdf_path.name}: only 1-DOF revolute joints are supported")
    joints, names, order = plant_joints(plant, model, desc)
    lower, upper = position_limits(plant, desc, order)
    effort = np.array(
        [plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()]
    )
    # actuator order == velocity order for this plant (one actuator per joint, added in
    # joint order); check rather than assume
    act_joint = [
        plant.get_joint_actuator(i).joint().velocity_start()
        for i in plant.GetJointActuatorIndices()
    ]
    if act_joint != list(range(n)):
        raise ConfigError("actuators are not in joint velocity order")

    control_plant = MultibodyPlant(0.0)
    add_robot(control_plant)
    control_plant.Finalize()
    kp = per_joint(opt.kp, n, "kp")
    kd = per_joint(opt.kd, n, "kd")
    ki = per_joint(opt.ki, n, "ki")
    idc = builder.AddSystem(InverseDynamicsController(control_plant, kp, ki, kd, True))
    idc.set_name("inverse_dynamics_controller")
    sat = builder.AddSystem(Saturation(-effort, effort))
    sat.set_name("effort_limits")
    builder.Connect(plant.get_state_output_port(model), idc.get_input_port_estimated_state())
    builder.Connect(idc.get_output_port_control(), sat.get_input_port())
    builder.Connect(sat.get_output_port(), plant.get_actuation_input_port(model))
    builder.ExportInput(idc.get_input_port_desired_state(), "desired_state")
    builder.ExportInput(idc.get_input_port_desired_acceleration(), "desired_acceleration")
    builder.ExportOutput(plant.get_state_output_port(model), "robot_state")
    builder.ExportOutput(idc.get_output_port_control(), "control_torque")

    meshcat = visualizer = None
    if record:
        # Loopback only: Drake's default host "*" would listen on every interface.
        meshcat = Meshcat(MeshcatParams(host="localhost", show_stats_plot=False))
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder,
            scene_graph,
            meshcat,
            MeshcatVisualizerParams(publish_period=1.0 / opt.meshcat_fps),
        )
    diagram = builder.Build()
    return CellDiagram(
        diagram=diagram,
        plant=plant,
        scene_graph=scene_graph,
        model=model,
        control_plant=control_plant,
        controller=idc,
        joint_names=tuple(names),
        joints=joints,
        n=n,
        lower=lower,
        upper=upper,
        velocity_limits=desc.velocity_limits[order],
        acceleration_limits=desc.acceleration_limits[order],
        effort_limits=effort,
        home=desc.home[order],
        tcp=plant.GetFrameByName(desc.tcp_frame, model),
        simulator=Simulator(diagram),
        meshcat=meshcat,
        visualizer=visualizer,
        parser_warnings=warnings_seen[0] if warnings_seen else None,
    )
