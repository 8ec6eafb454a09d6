"""What a beam answers, in real units (:class:`NodeVersion`, :class:`Telemetry`,
:class:`IkStatus`, :class:`FaultReport`), its refusals and chain faults (:class:`NodeRefused`,
:class:`ChainFault`, the ``RM_ERR_*`` names), and the one encoding of an IK_CONFIG request
(:func:`ik_config_fields`)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from .. import facts
from .. import protocol as proto
from ..errors import InputError, NodeFault

NODE_FAULTS = frozenset(proto.ENUMS["node_fault"].values())
NEIGHBOUR_LOST = proto.ENUMS["node_fault"]["NEIGHBOUR_LOST"]
NEIGHBOUR_RESET = proto.ENUMS["node_fault"]["NEIGHBOUR_RESET"]
HOST = -1  # "noticed by" of what the host itself noticed about node 0

#: ``RM_ERR_*`` names by value (shared/facts.json, the declaration rm_err.h is generated from).
ERROR_NAMES = facts.ERR_NAMES


def error_name(code: int) -> str:
    return ERROR_NAMES.get(code, f"error {code}")


IK_STATUS_NAMES = {v: k.lower() for k, v in proto.ENUMS["ik_status"].items()}
SETPOINT_KINDS = {v: k.lower() for k, v in proto.ENUMS["setpoint_kind"].items()}


@dataclass(frozen=True)
class NodeVersion:
    node: int
    major: int
    minor: int
    patch: int
    build_id: int
    protocol: int

    @property
    def version(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"

    def older_than(self, version: tuple[int, int, int], protocol: int = proto.VERSION) -> bool:
        """True if this node's firmware (or the protocol it speaks) predates the host's."""
        return (self.major, self.minor, self.patch) < version or self.protocol < protocol

    @classmethod
    def from_message(cls, msg: proto.Message) -> NodeVersion:
        f = msg.fields
        return cls(f["node"], f["major"], f["minor"], f["patch"], f["build_id"], f["protocol"])

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "version": self.version, "build_id": f"{self.build_id:08x}"}


@dataclass(frozen=True)
class Telemetry:
    """One TELEMETRY message in real units."""

    node: int
    temp_c: float
    kind: str
    setpoint: float
    temp_target_c: float
    duty: float
    kappa_target: float
    faults: int
    state: int
    received_s: float  # the client's clock on arrival [s]

    @classmethod
    def from_message(cls, msg: proto.Message, now_s: float) -> Telemetry:
        f = msg.fields
        return cls(node=f["node"], temp_c=proto.from_fixed(f["temp_c"], "q8_8"),
                   kind=SETPOINT_KINDS.get(f["kind"], str(f["kind"])),
                   setpoint=proto.from_fixed(f["setpoint"], "q16_16"),
                   temp_target_c=proto.from_fixed(f["temp_target_c"], "q8_8"),
                   duty=proto.from_fixed(f["duty"], "q1_15"),
                   kappa_target=proto.from_fixed(f["kappa_target"], "q16_16"),
                   faults=f["faults"], state=f["state"], received_s=now_s)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        del out["received_s"]
        return out


@dataclass(frozen=True)
class IkStatus:
    node: int
    status: str      # converged, max_iterations, local_minimum, unreachable, running, aborted
    sweeps: int
    error: float     # scaled tip error norm (inf when node 0 had none to report)
    reason: str = ""  # why, when status is "aborted" (never empty then)
    fault: ChainFault | None = field(default=None, compare=False)  # who broke the solve

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    @property
    def running(self) -> bool:
        return self.status == "running"

    @classmethod
    def from_message(cls, msg: proto.Message) -> IkStatus:
        f = msg.fields
        error = math.inf if f["error"] == 0xFFFFFFFF else proto.from_fixed(f["error"], "q8_24")
        return cls(f["node"], IK_STATUS_NAMES.get(f["status"], f"status {f['status']}"),
                   f["sweeps"], error)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"node": self.node, "status": self.status,
                               "sweeps": self.sweeps, "error": self.error}
        if self.reason:
            out["reason"] = self.reason
        return out


@dataclass(frozen=True)
class FaultReport:
    node: int
    code: int
    value: int
    received_s: float


def ik_config_fields(length_m: float, window: int = 3, **options: Any) -> dict[str, int]:
    """IK_CONFIG fields for element length ``length_m`` [m], window ``window`` and
    :class:`robomat.reference.ik.IKOptions` fields, in the firmware's formats (the one encoding:
    ``robomat.sim.chain.Chain.configure_ik`` uses it too; the angle fields are Q4.28)."""
    from ..reference import ik

    unknown = set(options) - set(ik.IKOptions.__dataclass_fields__)
    if unknown:
        raise InputError(f"unknown IK option(s): {', '.join(sorted(unknown))}")
    o = ik.IKOptions(**options)
    if not 0.0 < length_m < 2.0:
        raise InputError(f"element length {length_m} m outside the firmware's range (0, 2) m")
    if not 1 <= window <= facts.IK_WINDOW_MAX:
        raise InputError(f"IK window {window} outside the firmware's range "
                         f"1..{facts.IK_WINDOW_MAX}")
    q28 = float(1 << 28)
    tol = 0 if o.position_tolerance_m is None else max(1, round(o.position_tolerance_m
                                                                 * float(1 << 32)))
    if tol > 0xFFFFFFFF:
        raise InputError(f"position tolerance {o.position_tolerance_m} m must be < 1 m")
    return {"length": max(1, proto.to_fixed(length_m, "q2_30")), "window": window,
            "local_iterations": int(o.local_iterations),
            "max_sweeps": (facts.IK_DEFAULT_MAX_SWEEPS if o.max_iterations is None
                           else int(o.max_iterations)),
            "stall_sweeps": (facts.IK_DEFAULT_STALL_SWEEPS if o.stall_iterations is None
                             else int(o.stall_iterations)),
            "theta_max": round(o.theta_max * q28), "max_step": round(o.max_step_rad * q28),
            "damping": proto.to_fixed(o.damping, "q8_24"),
            "orientation_tolerance": max(1, round(o.orientation_tolerance_rad * q28)),
            "position_tolerance": tol}


class ChainFault(NodeFault):
    """A node stopped answering or restarted while the host waited: ``who`` is that node,
    ``noticed_by`` the neighbour that reported it (:data:`HOST` for node 0, which the host
    watches itself), ``code`` NEIGHBOUR_LOST or NEIGHBOUR_RESET."""

    def __init__(self, who: int, noticed_by: int, code: int, waiting_for: str,
                 report_index: int | None = None) -> None:
        self.who, self.noticed_by, self.code, self.waiting_for = who, noticed_by, code, waiting_for
        self.report_index = report_index  # the FAULT_REPORT's place in the journal, if kept
        what = "reset" if code == NEIGHBOUR_RESET else "stopped answering"
        by = "the host" if noticed_by == HOST else f"node {noticed_by}"
        super().__init__(f"node {who} {what} (noticed by {by}, waiting for {waiting_for})")


class NodeRefused(NodeFault):
    """A node answered a request with a non-zero ERROR: ``code`` is its RM_ERR_* value."""

    def __init__(self, node: int, request: str, code: int) -> None:
        self.node, self.request, self.code = node, request, code
        super().__init__(f"node {node} refused {request}: {error_name(code)} ({code})")
