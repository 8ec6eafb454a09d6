"""The distributed IK with every pass solving: ``ik.solve(method="symmetric")``.

The schedule the firmware runs (docs/node.md, "The IK over the wire"), written out message
for message as its float reference (rm_ik.c's rm_ik_on_forward / rm_ik_on_backward follow
it step for step, in fixed point). Same window solve (``ik.Node._solve_window``), goal,
stall rule and escapes as ``method="distributed"``; what changes is that the backward pass
solves too.

* **forward pass** (base -> tip), node s receives ``ForwardMsg``: the pose of the chain
  before s - m + 1, the values q_{s-m+1} .. q_{s-1} as those nodes committed them, the
  window values q_s .. q_{s+m-2} the window before left (hints), and node 0's escape flag.
  It forms its prefix from them, solves its window s .. s+m-1 against the suffix the last
  backward pass left (as ``method="distributed"``), commits q_s and keeps the pose and the
  values behind it for its backward step. The tip measures the error.
* **backward pass** (tip -> base), right behind the forward one unless the tip met the
  goal: node j receives ``BackwardMsg``: the pose of the chain beyond its forward window
  and the values q_{j+1} .. q_{j+m-1} ahead (as ``ik.SuffixMsg``), and the hints
  q_{j-m+2} .. q_j of the window after it. It solves its window j-m+1 .. j with the prefix
  it kept (the nodes before that window have not moved since) and the suffix beyond j (the
  nodes after it have just moved, and say how), commits q_j and passes on. Node 0 then
  holds the whole chain's pose: it measures the error, decides (converged, stalled,
  max_sweeps) and keeps the stall rule (``ik.Node.note_error``, once per sweep). An escape
  it arms travels as the next forward pass's mirror flag, so every node mirrors in the
  same pass.
* **the pass roles** (node 0 sets them in each forward pass's flags, so every node knows
  them before its step): the first sweep solves both ways; from the second on only the
  backward passes solve (the forward ones carry the poses and values the backward windows
  need); once a sweep leaves node 0's error above half of the sweep's before
  (``TAIL_GAIN``), only the forward passes solve, the backward ones carry, as in
  ``method="distributed"``. Measured (``robomat bench wire``, ``robomat bench quality``):
  a solving pass after one in the other direction gains little on most goals (random
  reachable goals at n = 100: 0.36 -> 0.27 against 0.36 -> 0.007 for a second forward
  pass) and leaves a state that later passes improve slowly (both ways solving every sweep,
  they took 23-30 sweeps where the forward-only schedule takes 2-3), while passes in one
  direction keep gaining; the first backward pass is the exception that pays on the
  paper's configurations from straight (1 sweep instead of 2 from n = 100 on). Near the
  bend limit (d, e from random starts) the tail creeps in the backward direction, and the
  forward one finishes it as fast as the forward-only schedule.
* **done**: a tip that meets the goal sends ``DoneMsg`` (its error) instead; no window
  moves, and node 0 reports converged.

Both passes are exact block-coordinate steps on the true cost (each window keeps only steps
that lower it, with exact prefix and suffix), so the cost never rises from one window to
the next, in either direction: the same convergence argument as one direction's, with
twice the solving per pass. From straight the first forward pass starts at once
(``ik.Node.straight_start``), else a carrying backward pass distributes the start's
suffixes first, as in ``method="distributed"``.

The counts of the value lists follow from the receiver's index (min(s, m - 1) behind,
min(m - 1, n - s) hints forward; min(m - 1, n - 1 - j) ahead, min(j + 1, m - 1) hints
backward), so the wire forms have fixed slots (shared/protocol.json).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import kinematics as kin
from .ik_problem import IKOptions, _Problem
from .kinematics import FloatArray

if TYPE_CHECKING:  # ik imports this module
    from .ik import Node

Pair = tuple[float, float]
MIRROR = np.diag([-1.0, -1.0, 1.0, 1.0])  # D: T(-kappa, tau) = D T(kappa, tau) D
SLOTS = 2  # value slots per list on the wire: RM_IK_WINDOW_MAX - 1
TAIL_GAIN = 0.5  # a sweep leaving more of the error than this hands the solve to the forward passes


def pass_message_bytes(kind: str, window: int, planar: bool) -> int:
    """Payload bytes (id excluded, as ``ik.goal_message_bytes``) of IK_FORWARD /
    IK_BACKWARD / IK_DONE or their planar forms, shared/protocol.json: the pose (planar:
    w, y, x, z in 24-bit fields; else 7 x 32 bits), SLOTS values near (24-bit bends planar,
    2 x 32 bits else) and SLOTS hints (16 bits a degree of freedom), the sweep (u8), and the
    forward pass's flags (u8). ``window`` is accepted for the callers' symmetry: the slots
    are fixed."""
    del window
    if kind == "done":
        return 4 + 1
    pose, near, hint = (12, 3, 2) if planar else (28, 8, 4)
    return pose + SLOTS * (near + hint) + 1 + (kind == "forward")


@dataclass
class ForwardMsg:
    """Forward pass, node s-1 -> s (IK_FORWARD)."""

    quat: FloatArray
    position: FloatArray
    behind: list[Pair]   # q_{s-m+1} .. q_{s-1}, committed (min(s, m - 1) of them)
    hints: list[Pair]    # q_s .. q_{s+m-2}, the window before's result (min(m - 1, n - s))
    mirror: bool         # node 0 armed a stall escape: mirror before the step
    carry_forward: bool  # this pass only carries (node 0's pass roles, below)
    carry_backward: bool  # so does the backward pass after it
    sweep: int


@dataclass
class BackwardMsg:
    """Backward pass, node j+1 -> j (IK_BACKWARD)."""

    quat: FloatArray
    position: FloatArray
    ahead: list[Pair]    # q_{j+1} .. q_{j+m-1}, committed (min(m - 1, n - 1 - j))
    hints: list[Pair]    # q_{j-m+2} .. q_j, the window after's result (min(j + 1, m - 1))
    sweep: int


@dataclass
class DoneMsg:
    """The pass that only tells the base the tip met the goal (IK_DONE)."""

    error: float
    sweep: int


def _chain(start: FloatArray, values: list[Pair], length: float) -> FloatArray:
    out = start.copy()
    for k, t in values:
        out = out @ kin.element_transform(k, t, length)
    return out


class SymmetricNode:
    """One element's share: an ``ik.Node`` (own value, values ahead, suffix, goal; node 0's
    stall rule) and what its backward window needs besides: the pose before the window and
    the values behind, from the last forward pass."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.prefix_back = np.eye(4)
        self.behind: list[Pair] = []
        self.carry_forward = False   # this sweep's forward pass only carries
        self.carry_backward = False  # this sweep's backward pass only carries
        self.tail = False            # node 0: the tail rule fired (forward passes solve)
        self.last_error = math.inf   # node 0: its measurement after the sweep before

    def on_forward(self, msg: ForwardMsg | None, sweep: int,
                   ) -> tuple[ForwardMsg | None, float, bool]:
        """Forward step of sweep ``sweep``; ``msg`` None at node 0. Returns the message to
        the tip, or None at the tip with its measurement (scaled error, done)."""
        from .ik import pose_from_wire, pose_to_wire

        nd = self.node
        m, n, length = nd.window, nd.n, nd.prob.length
        if msg is None:
            mirror = nd.mirror_pending  # node 0's own stall rule armed it
            self.carry_forward = sweep > 1 and not self.tail
            self.carry_backward = self.tail
            self.prefix_back, self.behind = np.eye(4), []
        else:
            mirror = msg.mirror
            self.carry_forward, self.carry_backward = msg.carry_forward, msg.carry_backward
            self.prefix_back = pose_from_wire(msg.quat, msg.position)
            self.behind = list(msg.behind)
        if mirror:
            nd._mirror()  # own value, the values ahead and the suffix; the rest came mirrored
        prefix = _chain(self.prefix_back, self.behind, length)
        values = [(nd.kappa, nd.tau)] + nd.ahead
        if msg is not None and not self.carry_forward:  # a carrying pass moves nothing
            values[: len(msg.hints)] = list(msg.hints)
        if nd.index <= n - m and not self.carry_forward:
            values = nd._solve_window(prefix, values)
            nd.local_solves += 1
        nd.kappa, nd.tau = values[0]
        if nd.index == n - 1:
            tip = prefix @ kin.element_transform(nd.kappa, nd.tau, length)
            return None, math.sqrt(nd.prob.cost(tip)), nd.prob.done(tip)
        # q_{s-m+1} .. q_s: the first leaves the next node's window, the rest are its behind
        full = self.behind + [(nd.kappa, nd.tau)]
        cut = max(0, len(full) - (m - 1))
        quat, pos = pose_to_wire(_chain(self.prefix_back, full[:cut], length))
        return ForwardMsg(quat, pos, full[cut:], values[1:m], mirror, self.carry_forward,
                          self.carry_backward, sweep), 0.0, False

    def on_backward(self, msg: BackwardMsg | None, sweep: int,
                    ) -> tuple[BackwardMsg | None, float, bool]:
        """Backward step of sweep ``sweep``; ``msg`` None at the tip (right after its forward
        step, the tip not done). Returns the message to the base, or None at node 0 with its
        measurement (scaled error, done), on which node 0 notes its stall rule."""
        from .ik import pose_from_wire

        nd = self.node
        m, length = nd.window, nd.prob.length
        if msg is not None:
            nd.suffix = pose_from_wire(msg.quat, msg.position)
            nd.ahead = list(msg.ahead)
        beyond = _chain(np.eye(4), nd.ahead, length) @ nd.suffix  # the chain after j
        values = self.behind + [(nd.kappa, nd.tau)]
        if msg is not None and not self.carry_backward:
            values[len(values) - len(msg.hints):] = list(msg.hints)
        if len(values) == m and not self.carry_backward:
            saved = nd.suffix
            nd.suffix = beyond
            values = nd._solve_window(self.prefix_back, values)
            nd.suffix = saved
            nd.local_solves += 1
        nd.kappa, nd.tau = values[-1]
        if nd.index == 0:
            tip = kin.element_transform(nd.kappa, nd.tau, length) @ beyond
            error, done = math.sqrt(nd.prob.cost(tip)), nd.prob.done(tip)
            nd.note_error(error, done, sweep)
            if error > TAIL_GAIN * self.last_error:
                self.tail = True
            self.last_error = error
            return None, error, done
        out = nd.make_suffix(0.0, False, sweep)
        return BackwardMsg(out.quat, out.position, out.ahead, values[:-1], sweep), 0.0, False


def solve_symmetric(prob: _Problem, kappa: FloatArray, tau: FloatArray, window: int,
                    opts: IKOptions, max_sweeps: int, stall: int,
                    passes: list[str] | None = None,
                    ) -> tuple[FloatArray, FloatArray, bool, bool, int, int, int, int, int,
                               list[float]]:
    """The schedule of the module docstring; returns what ``ik._solve_distributed`` does
    (history: the error after every pass, the first entry the start's; the byte count is
    the payloads' of shared/protocol.json's messages). ``passes``, if given, receives the
    kind of every pass after the goal: "carry" (a bent start's suffixes), "forward",
    "backward", "carry forward" / "carry backward" (IK_FORWARD / IK_BACKWARD frames of a
    pass that only carries, by the pass roles) or "done" (the tip met the goal: a pass
    that only says so)."""
    from .ik import Node, first_pass, goal_message_bytes, suffix_message_bytes

    log = passes if passes is not None else []
    n = kappa.shape[0]
    base = [Node(i, n, window, prob, float(kappa[i]), float(tau[i]), opts, stall)
            for i in range(n)]
    nodes = [SymmetricNode(b) for b in base]
    messages, nbytes = n - 1, (n - 1) * goal_message_bytes()
    if first_pass(base, kappa, tau):
        messages += n - 1
        nbytes += (n - 1) * suffix_message_bytes(window)
        log.append("carry")
    history = [math.sqrt(prob.cost(kin.tip_pose(kappa, tau, prob.length)))]
    converged = stalled = False
    sweeps = 0
    while not converged and sweeps < max_sweeps:
        sweeps += 1
        fwd: ForwardMsg | None = None
        tip_error, tip_done = math.inf, False
        for node in nodes:
            fwd, tip_error, tip_done = node.on_forward(fwd, sweeps)
        history.append(tip_error)
        messages += 2 * (n - 1)
        nbytes += (n - 1) * pass_message_bytes("forward", window, prob.planar)
        log.append("carry forward" if nodes[0].carry_forward else "forward")
        if tip_done:  # the base learns it from a short pass; no window moves
            nbytes += (n - 1) * pass_message_bytes("done", window, prob.planar)
            log.append("done")
            converged = True
            break
        bwd: BackwardMsg | None = None
        base_error, base_done = math.inf, False
        log.append("carry backward" if nodes[0].carry_backward else "backward")
        for node in reversed(nodes):
            bwd, base_error, base_done = node.on_backward(bwd, sweeps)
        nbytes += (n - 1) * pass_message_bytes("backward", window, prob.planar)
        history.append(base_error)
        converged = base_done
        if not converged and base[0].stalled:
            stalled = True
            break
    k_out = np.array([b.kappa for b in base])
    t_out = np.array([b.tau for b in base])
    return (k_out, t_out, converged, stalled, sweeps, sum(b.local_solves for b in base),
            messages, nbytes, base[0].escapes, history)
