"""Kinematic anchoring: joint angles -> the 6D pose of every tactile sensor in the hand frame.

Paper: "Spatially-Anchored Tactile Representation", step (1): "compute its 6D pose via forward
kinematics based on current joint angles", anchored to "the hand's URDF coordinate system (i.e., the
wrist reference frame)"; the world-frame ablation uses the URDF root frame instead.

Built on pytorch-kinematics (batched, differentiable FK from URDF, with an analytical backward).
"""

from __future__ import annotations

import contextlib
import logging
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import pytorch_kinematics as pk
import torch
from pytorch_kinematics.urdf_parser_py.xml_reflection import core as _xmlr_core
from scipy.spatial.transform import Rotation
from torch import Tensor

from sata.kinematics.pose import invert_transform
from sata.kinematics.urdf import URDFError, URDFTree, read_urdf_tree
from sata.utils.exact import ExactConstantsModule

log = logging.getLogger(__name__)


class SensorPoses:
    """Output of ``SensorKinematics.forward``; also readable as a dict (``poses['T_base_sensor']``).

    T_base_sensor: (*batch, S, 4, 4), sensor -> its hand base link (the SaTA anchor frame).
    T_world_sensor: (*batch, S, 4, 4), sensor -> URDF root (or the world, given ``T_world_root``);
        computed on first access, so a hand-frame policy never pays for the arm's kinematics.
    """

    def __init__(self, T_base_sensor: Tensor, world: Callable[[], Tensor] | Tensor, sensor_links: tuple[str, ...]):
        self.T_base_sensor = T_base_sensor
        self._world = world
        self.sensor_links = sensor_links

    @property
    def T_world_sensor(self) -> Tensor:
        if callable(self._world):
            self._world = self._world()
        return self._world

    def __getitem__(self, key: str) -> Tensor:
        if key not in self.keys():
            raise KeyError(f"unknown key {key!r}; known: 'T_base_sensor', 'T_world_sensor'")
        return getattr(self, key)

    def keys(self) -> tuple[str, str]:
        return ("T_base_sensor", "T_world_sensor")

    def __repr__(self) -> str:
        return f"SensorPoses(T_base_sensor={tuple(self.T_base_sensor.shape)}, sensors={list(self.sensor_links)})"


@contextlib.contextmanager
def _quiet_urdf_parser(messages: list[str]):
    """Collects urdf_parser_py's stderr complaints (it reports the <mujoco> tag as unknown)."""
    saved = _xmlr_core.on_error
    _xmlr_core.on_error = messages.append
    try:
        yield
    finally:
        _xmlr_core.on_error = saved


_REPORTED: set[tuple[str, str]] = set()  # (URDF path, message) already logged by this process


def _report_parser_messages(path: str, messages: list[str]) -> None:
    """urdf_parser_py's complaints, once per file and process, with its unknown tags in one line (the LEAP Hand
    has a <joint_properties> in every joint; none of them matter to kinematics). The <mujoco> tag is expected."""
    unknown: dict[str, int] = {}
    other = []
    for m in messages:
        found = re.match(r'Unknown tag "([^"]+)"', m)
        if found:
            if found.group(1) != "mujoco":
                unknown[found.group(1)] = unknown.get(found.group(1), 0) + 1
        elif "mujoco" not in m:
            other.append(m)
    if unknown:
        tags = ", ".join(f"<{t}> ({n}x)" for t, n in unknown.items())
        other.insert(0, f"tags that kinematics does not use, ignored: {tags}")
    for m in other:
        if (path, m) not in _REPORTED:
            _REPORTED.add((path, m))
            log.warning("%s: %s", path, m)


def _origin_matrix(xyz, rpy) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()  # URDF: R = Rz(yaw) Ry(pitch) Rx(roll)
    T[:3, 3] = xyz
    return T


def _exact_chain_constants(chain: pk.Chain, tree: URDFTree) -> tuple[Tensor, Tensor]:
    """Recomputes a pytorch-kinematics chain's joint offsets and axes in float64 from the URDF.

    pytorch-kinematics 0.10 converts every URDF origin through float32 tensors, even for a chain later
    moved to float64, which leaves errors of about 1e-7 rad and 5e-9 m on a hand (measured against
    MuJoCo). We rebuild the same constants in float64 so that float64 FK is exact to rounding.
    Returns (static offsets (F, 4, 4), joint axes (J_chain, 3)), float64, in the chain's indexing.
    """
    by_child = {j.child: j for j in tree.joints}
    offsets = chain._static_offsets.detach().clone().to(torch.float64)
    axes = chain.axes.detach().clone().to(torch.float64)
    names = chain.get_joint_parameter_names()
    for idx, frame in chain.idx_to_frame.items():
        j = by_child.get(frame)
        if j is None:  # the root frame
            continue
        offsets[idx] = torch.from_numpy(_origin_matrix(j.origin_xyz, j.origin_rpy))
        if j.kind != "fixed":
            a = np.asarray(j.axis)
            axes[names.index(j.name)] = torch.from_numpy(a / np.linalg.norm(a))
    return offsets, axes


def _path_tables(tree: URDFTree, paths: list[tuple[str, str]], q_index: Mapping[str, int], zero_index: int):
    """Step constants for the path kernel, float64 numpy.

    A path from link a down to link b is T_a_b = prod_k (O_k M_k(q_k)), with O_k the fixed transform
    up to movable joint k (its origin, with any fixed joints before it folded in) and M_k the joint's
    motion; the fixed transforms after the last movable joint are folded into the last step. With
    Rodrigues, M(q) = [I + sin(q) K + (1 - cos(q)) K^2, q a], so every step is affine in
    (sin q, 1 - cos q, q) with constant coefficients:
        R_step = C0 + sin(q) C1 + vers(q) C2,   t_step = c0 + sin(q) c1 + vers(q) c2 + q c3.
    Paths are padded to the longest with identity steps whose joint value is a constant zero.
    """
    per_path = []
    for a, b in paths:
        steps, pending = [], np.eye(4)
        for j in tree.joints_between(a, b):
            pending = pending @ _origin_matrix(j.origin_xyz, j.origin_rpy)
            if j.kind == "fixed":
                continue
            axis = np.asarray(j.axis) / np.linalg.norm(j.axis)
            steps.append([pending, j.kind, axis, q_index[j.name], np.eye(4)])
            pending = np.eye(4)
        if steps:
            steps[-1][4] = pending  # E: what follows the last movable joint
        else:
            steps.append([pending, "fixed", np.zeros(3), zero_index, np.eye(4)])
        per_path.append(steps)
    P, D = len(paths), max(len(st) for st in per_path)
    # coef[p * D + d, 4 * i + j, k]: entry (i, j) of the step's 4x4 transform as a function of the basis
    # k in (1, sin q, 1 - cos q, q). Padding steps are the identity.
    coef = np.zeros((P, D, 4, 4, 4))
    coef[:, :, :, :, 0] = np.eye(4)
    qidx = np.full((P, D), zero_index, dtype=np.int64)
    for p, steps in enumerate(per_path):
        for d, (O, kind, axis, qi, E) in enumerate(steps):
            qidx[p, d] = qi
            OR, Ot, ER, Et = O[:3, :3], O[:3, 3], E[:3, :3], E[:3, 3]
            K = np.zeros((3, 3))
            a_trans = np.zeros(3)
            if kind == "prismatic":
                a_trans = axis
            elif kind in ("revolute", "continuous"):
                x, y, z = axis
                K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
            K2 = K @ K
            coef[p, d, :3, :3, 0], coef[p, d, :3, 3, 0] = OR @ ER, OR @ Et + Ot
            coef[p, d, :3, :3, 1], coef[p, d, :3, 3, 1] = OR @ K @ ER, OR @ K @ Et
            coef[p, d, :3, :3, 2], coef[p, d, :3, 3, 2] = OR @ K2 @ ER, OR @ K2 @ Et
            coef[p, d, :3, 3, 3] = OR @ a_trans
    return coef.reshape(P * D, 16, 4), qidx


def _compose(a: Tensor, b: Tensor) -> Tensor:
    """Products a @ b of 4x4 transforms laid out (..., 4, 4, N), the batch N last.

    One broadcast multiply and one sum over contiguous batch vectors: on a CPU this is several times
    faster than a batched matmul of many tiny matrices, where per-matrix overhead dominates.
    """
    return (a.unsqueeze(-2) * b.unsqueeze(-4)).sum(dim=-3)  # (..., 4, k, 4, N) summed over k -> (..., 4, 4, N)


def _compose_all(T: Tensor) -> Tensor:
    """(P, D, 4, 4, N) steps -> (P, 4, 4, N), their product in order, neighbours pairwise."""
    while T.shape[1] > 1:
        D, h = T.shape[1], T.shape[1] // 2
        paired = _compose(T[:, 0 : 2 * h : 2], T[:, 1 : 2 * h : 2])  # (P, h, 4, 4, N)
        T = torch.cat([paired, T[:, 2 * h :]], dim=1) if D % 2 else paired
    return T[:, 0]


def _to_matrix(T: Tensor) -> Tensor:
    """(P, 4, 4, N) -> (N, P, 4, 4)."""
    return T.permute(3, 0, 1, 2)


BACKENDS = ("paths", "pytorch_kinematics")


class SensorKinematics(ExactConstantsModule):
    """Batched, differentiable poses of tactile sensor links from joint angles.

    ``forward(q)`` with q (*batch, J) in the order of ``joint_names`` returns ``SensorPoses`` with
    ``T_base_sensor`` and ``T_world_sensor``, both (*batch, S, 4, 4), S = len(sensor_links).

    Each sensor is anchored to a base link: one ``base_link`` for all (a single hand) or one per
    sensor (a bimanual robot, where each sensor belongs to its own hand's palm). The module follows
    ``.to(dtype/device)``; it holds no learnable parameters and saves nothing in a state dict.

    Two interchangeable backends compute the same transforms (tests check both against MuJoCo):

    * ``"paths"`` (default): composes only the joints between each sensor and its base (and between
      each base and the root), all sensors at once; about 5x faster than the whole-tree FK for a
      bimanual hand, see ``docs/benchmarks.md``.
    * ``"pytorch_kinematics"``: pytorch-kinematics' whole-tree FK (``forward_kinematics_tensor``),
      with its analytical backward.
    """

    def __init__(
        self,
        chain: pk.Chain,
        tree: URDFTree,
        joint_names: Sequence[str],
        base_links: Sequence[str],
        sensor_links: Sequence[str],
        joint_defaults: Mapping[str, float],
        backend: str = "paths",
    ):
        super().__init__()
        if backend not in BACKENDS:
            raise ValueError(f"unknown kinematics backend {backend!r}; known: {', '.join(BACKENDS)}")
        self.backend = backend
        self.chain = chain
        self.tree = tree
        self.urdf_path = tree.path
        self.joint_names = tuple(joint_names)
        self.base_links = tuple(base_links)
        self.sensor_links = tuple(sensor_links)
        chain_joints = chain.get_joint_parameter_names()
        # q_ext = [q, values of the held joints, 0]; the held joints are the URDF's other movable joints.
        held = [n for n in chain_joints if n not in self.joint_names]
        self.held_joints = tuple(held)
        q_index = {n: i for i, n in enumerate(self.joint_names)}
        q_index.update({n: len(self.joint_names) + i for i, n in enumerate(held)})
        zero_index = len(self.joint_names) + len(held)
        held_q = [float(joint_defaults.get(n, 0.0)) for n in held] + [0.0]
        # pytorch-kinematics backend: q_full = q_ext[:, perm] in the chain's joint order.
        self.register_buffer("_perm", torch.tensor([q_index[n] for n in chain_joints]), persistent=False)
        self.register_buffer("_sensor_frame", chain.get_frame_indices(*self.sensor_links), persistent=False)
        self.register_buffer("_base_frame", chain.get_frame_indices(*self.base_links), persistent=False)
        # Path backend: S paths base -> sensor, and one root -> base path per distinct base (these
        # only when T_world_sensor is read).
        bases = list(dict.fromkeys(self.base_links))
        sensor_coef, sensor_qidx = _path_tables(
            tree, list(zip(self.base_links, self.sensor_links, strict=True)), q_index, zero_index
        )
        base_coef, base_qidx = _path_tables(tree, [(tree.root, b) for b in bases], q_index, zero_index)
        self.register_buffer("_sensor_qidx", torch.from_numpy(sensor_qidx), persistent=False)  # (S, D_s)
        self.register_buffer("_base_qidx", torch.from_numpy(base_qidx), persistent=False)  # (n_bases, D_b)
        self.register_buffer(
            "_base_of_sensor", torch.tensor([bases.index(b) for b in self.base_links]), persistent=False
        )  # (S,)
        # Real-valued constants, computed in float64; every dtype/device move starts from those masters,
        # so .float() followed by .double() loses nothing.
        self.register_exact_buffer("_sensor_coef", torch.from_numpy(sensor_coef))  # (S * D_s, 16, 4)
        self.register_exact_buffer("_base_coef", torch.from_numpy(base_coef))  # (n_bases * D_b, 16, 4)
        self.register_exact_buffer("_held_q", torch.tensor(held_q))  # (held + 1,)
        pk_offsets, pk_axes = _exact_chain_constants(chain, tree)
        self.register_exact_buffer("_pk_offsets", pk_offsets)  # (F, 4, 4)
        self.register_exact_buffer("_pk_axes", pk_axes)  # (J_chain, 3)
        self._constants_moved()

    # ----------------------------------------------------------------------------------------------
    @classmethod
    def from_urdf(
        cls,
        urdf_path: str | Path,
        joint_names: Sequence[str],
        base_link: str | Sequence[str],
        sensor_links: Sequence[str],
        joint_defaults: Mapping[str, float] | None = None,
        dtype: torch.dtype = torch.float32,
        device: str | torch.device = "cpu",
        backend: str = "paths",
    ) -> SensorKinematics:
        """Builds the module from a URDF file.

        Args:
            urdf_path: the robot's URDF.
            joint_names: the order of the joint-state vector q. Every movable joint between a sensor
                and its base link must be listed (or given in ``joint_defaults``); other movable joints
                of the URDF (an arm, another hand) are held at ``joint_defaults`` (0 when absent),
                which only affects ``T_world_sensor``.
            base_link: the hand frame, one link for all sensors or one per sensor.
            sensor_links: the tactile sensor links, in the order of the output's S axis.
            joint_defaults: values (rad or m) of joints that q does not carry.
            backend: "paths" (default) or "pytorch_kinematics"; both give the same transforms.
        """
        if backend not in BACKENDS:
            raise ValueError(f"unknown kinematics backend {backend!r}; known: {', '.join(BACKENDS)}")
        names = {"joint_names": list(joint_names), "sensor_links": list(sensor_links),
                 "joint_defaults": list(joint_defaults or {}),
                 "base_link": [base_link] if isinstance(base_link, str) else list(base_link)}  # fmt: skip
        for arg, values in names.items():
            for i, n in enumerate(values):
                if not isinstance(n, str):  # LEAP Hand's joints are named "0", "1", ...: 0 is not "0"
                    raise TypeError(f"{arg}[{i}] is {n!r} ({type(n).__name__}); expected a URDF name as a string, "
                                    f"e.g. {str(n)!r}")  # fmt: skip
        tree = read_urdf_tree(urdf_path)
        joint_names = list(joint_names)
        sensor_links = list(sensor_links)
        joint_defaults = dict(joint_defaults or {})
        base_links = [base_link] * len(sensor_links) if isinstance(base_link, str) else list(base_link)
        if not sensor_links:
            raise ValueError("sensor_links is empty: name at least one sensor link")
        if len(base_links) != len(sensor_links):
            raise ValueError(
                f"base_link gives {len(base_links)} links for {len(sensor_links)} sensors; "
                "pass one link, or one per sensor"
            )
        for role, names in (("sensor", sensor_links), ("base", base_links)):
            for n in names:
                if n not in tree.links:
                    raise ValueError(
                        f"unknown {role} link {n!r} in {tree.path}; its links are: {', '.join(tree.links)}"
                    )
        if len(set(sensor_links)) != len(sensor_links):
            raise ValueError(f"sensor_links repeats a link: {sensor_links}")
        movable = tree.movable_joints
        all_joints = [j.name for j in tree.joints]
        for n in list(joint_names) + list(joint_defaults):
            if n not in all_joints:
                raise ValueError(f"unknown joint {n!r} in {tree.path}; its movable joints are: {', '.join(movable)}")
            if n not in movable:
                raise ValueError(f"joint {n!r} in {tree.path} is fixed; its movable joints are: {', '.join(movable)}")
        if len(set(joint_names)) != len(joint_names):
            dupes = sorted({n for n in joint_names if joint_names.count(n) > 1})
            raise ValueError(f"joint_names repeats {dupes}")
        for base, sensor in zip(base_links, sensor_links, strict=True):
            for j in tree.joints_between(base, sensor):  # raises when the sensor is not below its base
                if j.kind != "fixed" and j.name not in joint_names and j.name not in joint_defaults:
                    raise ValueError(
                        f"joint {j.name!r} moves sensor {sensor!r} relative to base link {base!r} in {tree.path}, "
                        f"but it is neither in joint_names nor in joint_defaults; joint_names: {joint_names}"
                    )
        messages: list[str] = []
        try:
            with _quiet_urdf_parser(messages):
                chain = pk.build_chain_from_urdf(tree.text)
        except Exception as e:  # the structure passed our checks, so this is a malformed element
            raise URDFError(f"{tree.path}: pytorch-kinematics could not build the chain: {e!r}") from e
        _report_parser_messages(tree.path, messages)
        module = cls(chain, tree, joint_names, base_links, sensor_links, joint_defaults, backend=backend)
        return module.to(dtype=dtype, device=device)

    # ----------------------------------------------------------------------------------------------
    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_sensors(self) -> int:
        return len(self.sensor_links)

    @property
    def dtype(self) -> torch.dtype:
        return self._held_q.dtype

    def _constants_moved(self) -> None:
        # The pytorch-kinematics chain is not a module: move it alongside, with our exact constants for
        # the two tables its FK kernel (_fk_impl) reads.
        self.chain = self.chain.to(dtype=self._held_q.dtype, device=self._held_q.device)
        self.chain._static_offsets = self._pk_offsets
        self.chain.axes = self._pk_axes

    def joint_limits(self) -> tuple[Tensor, Tensor]:
        """(lower, upper), each (J,), in the order of ``joint_names`` (rad or m; inf if continuous)."""
        by_name = {j.name: j for j in self.tree.joints}
        lower = torch.tensor([by_name[n].lower for n in self.joint_names], dtype=self.dtype)
        upper = torch.tensor([by_name[n].upper for n in self.joint_names], dtype=self.dtype)
        return lower, upper

    def _paths(self, q_ext: Tensor, coef: Tensor, qidx: Tensor) -> Tensor:
        """Transforms of a group of paths, laid out (P, 4, 4, N)."""
        N, (P, D) = q_ext.shape[0], qidx.shape
        theta = q_ext.t()[qidx.reshape(-1)]  # (P * D, N)
        basis = torch.stack([torch.ones_like(theta), theta.sin(), 1.0 - theta.cos(), theta], dim=1)  # (P*D, 4, N)
        steps = torch.bmm(coef, basis).view(P, D, 4, 4, N)  # every step's transform
        return _compose_all(steps)  # (P, 4, 4, N)

    def forward(self, q: Tensor, T_world_root: Tensor | None = None) -> SensorPoses:
        """q: (*batch, J) joint positions (rad, m) in ``joint_names`` order.

        T_world_root: optional (4, 4) or (*batch, 4, 4) placement of the URDF root in the world
        (a robot base that moves between episodes); identity when omitted.
        """
        if not torch.is_tensor(q):  # NumPy arrays and lists: the same checks as a tensor, then converted
            try:
                q = torch.as_tensor(np.asarray(q, dtype=np.float64))
            except (TypeError, ValueError) as e:
                raise TypeError(f"q must be joint positions (a tensor, NumPy array or list of numbers); got "
                                f"{type(q).__name__} ({e})") from None  # fmt: skip
        if q.ndim < 1 or q.shape[-1] != self.num_joints:
            raise ValueError(
                f"expected a joint vector of width {self.num_joints} (shape (B, {self.num_joints})) in the order "
                f"{list(self.joint_names)}, got shape {tuple(q.shape)}"
            )
        batch, S = q.shape[:-1], self.num_sensors
        q = q.to(self.dtype).reshape(-1, self.num_joints)  # (N, J)
        N = q.shape[0]
        q_ext = torch.cat([q, self._held_q.expand(N, -1)], dim=-1)  # (N, J + held + 1)

        def place(T_root_sensor: Tensor) -> Tensor:  # (N, S, 4, 4) -> (*batch, S, 4, 4) in the world
            if T_world_root is not None:
                W = T_world_root.to(self.dtype)
                T_root_sensor = (W if W.ndim == 2 else W.reshape(N, 1, 4, 4)) @ T_root_sensor
            return T_root_sensor.reshape(*batch, S, 4, 4)

        if self.backend == "paths":
            T_bs = self._paths(q_ext, self._sensor_coef, self._sensor_qidx)  # (S, 4, 4, N): base -> sensor

            def world() -> Tensor:
                T_rb = self._paths(q_ext, self._base_coef, self._base_qidx)  # (n_bases, 4, 4, N)
                return place(_to_matrix(_compose(T_rb[self._base_of_sensor], T_bs)))  # root -> base -> sensor

            return SensorPoses(_to_matrix(T_bs).reshape(*batch, S, 4, 4), world, self.sensor_links)
        q_full = q_ext[:, self._perm]  # (N, J_chain) in the chain's joint order
        T_all = self.chain.forward_kinematics_tensor(q_full)  # (F, N, 4, 4), every frame in the root frame
        T_root_sensor = T_all[self._sensor_frame].transpose(0, 1)  # (N, S, 4, 4)
        T_root_base = T_all[self._base_frame].transpose(0, 1)  # (N, S, 4, 4)
        T_base_sensor = invert_transform(T_root_base) @ T_root_sensor  # (N, S, 4, 4)
        return SensorPoses(T_base_sensor.reshape(*batch, S, 4, 4), place(T_root_sensor), self.sensor_links)

    def extra_repr(self) -> str:
        return (
            f"urdf={self.urdf_path!r}, joints={self.num_joints}, sensors={list(self.sensor_links)}, "
            f"backend={self.backend!r}"
        )
