"""The distributed IK with every pass solving: ``ik.solve(method="symmetric")``.

Issue 13 item 3's next schedule, written out message for message as the float reference
a firmware port follows (the firmware still runs ``method="distributed"``; ``robomat bench
wire`` prices both on the wire). Same window solve (``ik.Node._solve_window``), same goal,
stall rule and escapes; what changes is that the backward pass solves too.

* **forward pass** (base -> tip), node s receives ``ForwardMsg``: the pose of the chain
  before s - m + 1, the values q_{s-m+1} .. q_{s-1} as those nodes committed them, the
  window values q_s .. q_{s+m-2} the window before left (hints), and node 0's last
  measurement. It forms its prefix from them, solves its window s .. s+m-1 against the
  suffix the last backward pass left (as ``method="distributed"``), commits q_s and keeps
  the pose and the values behind it for its backward step.
* **backward pass** (tip -> base), node j receives ``BackwardMsg``: the pose of the chain
  beyond its forward window and the values q_{j+1} .. q_{j+m-1} ahead (as
  ``ik.SuffixMsg``), the hints q_{j-m+2} .. q_j of the window after it, and the tip's
  last measurement. It solves its window j-m+1 .. j with the prefix it kept (the nodes
  before that window have not moved since) and the suffix beyond j (the nodes after it
  have just moved, and say how), commits q_j and passes on.

Both passes are exact block-coordinate steps on the true cost (each window keeps only steps
that lower it, with exact prefix and suffix), so the cost never rises from one window to
the next, in either direction: the same convergence argument as one direction's, with
twice the solving per pass. The tip measures the error after every forward pass, node 0
(which holds the whole chain's pose then) after every backward pass; each measurement
travels with the next pass, so every node notes the same errors in the same order, just
before its step in the pass after, and all agree on stalls and escapes without a message
of their own (the stall rule counts passes: ``2 x stall_sweeps``). Node 0 decides after
each backward pass; a sweep is a forward and a backward pass. From straight the first
forward pass starts at once (``ik.Node.straight_start``), else a carrying backward pass
distributes the start's suffixes first, as in ``method="distributed"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import kinematics as kin
from .ik_problem import PAIR_BYTES, POSE_BYTES, IKOptions, _Problem
from .kinematics import FloatArray

if TYPE_CHECKING:  # ik imports this module
    from .ik import Node

Pair = tuple[float, float]
MIRROR = np.diag([-1.0, -1.0, 1.0, 1.0])  # D: T(-kappa, tau) = D T(kappa, tau) D


@dataclass
class ForwardMsg:
    """Forward pass, node s-1 -> s."""

    quat: FloatArray
    position: FloatArray
    behind: list[Pair]   # q_{s-m+1} .. q_{s-1}, committed
    hints: list[Pair]    # q_s .. q_{s+m-2}, from the window before
    error: float         # node 0's measurement after the last backward pass (inf: none)
    done: bool
    sweep: int


@dataclass
class BackwardMsg:
    """Backward pass, node j+1 -> j."""

    quat: FloatArray
    position: FloatArray
    ahead: list[Pair]    # q_{j+1} .. q_{j+m-1}, committed
    hints: list[Pair]    # q_{j-m+2} .. q_j, from the window after
    error: float         # the tip's measurement after the last forward pass
    done: bool
    sweep: int


def done_message_bytes() -> int:
    """Payload of the pass that only carries the tip's verdict: error, sweep, flags."""
    return 4 + 2 + 1


def pass_message_bytes(window: int) -> int:
    """Payload of a ForwardMsg or a BackwardMsg (the same fields by size): pose, 2 (m - 1)
    values, error, sweep, flags and two counts."""
    return POSE_BYTES + PAIR_BYTES * 2 * (window - 1) + 4 + 2 + 1 + 2


def _chain(start: FloatArray, values: list[Pair], length: float) -> FloatArray:
    out = start.copy()
    for k, t in values:
        out = out @ kin.element_transform(k, t, length)
    return out


class SymmetricNode:
    """One element's share: an ``ik.Node`` (own value, values ahead, suffix, goal, stall
    rule) and what its backward window needs besides: the pose before it and the values
    behind."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.prefix_back = np.eye(4)
        self.behind: list[Pair] = []

    def _measure(self, tip: FloatArray, sweep: int) -> tuple[float, bool]:
        prob: _Problem = self.node.prob
        error, done = math.sqrt(prob.cost(tip)), prob.done(tip)
        self.node.note_error(error, done, sweep)
        return error, done

    def on_forward(self, msg: ForwardMsg | None, sweep: int, base_error: float,
                   base_done: bool) -> tuple[ForwardMsg | None, float, bool]:
        """Forward step of measurement number ``sweep`` (2 k - 1 in sweep k). Returns the
        message to the tip, or None at the tip with its measurement."""
        from .ik import pose_from_wire, pose_to_wire

        nd = self.node
        m, n, length = nd.window, nd.n, nd.prob.length
        if msg is not None:
            nd.note_error(msg.error, msg.done, sweep - 1)
            base_error, base_done = msg.error, msg.done
            self.prefix_back = pose_from_wire(msg.quat, msg.position)
            self.behind = list(msg.behind)
        else:
            self.prefix_back, self.behind = np.eye(4), []
        if nd.mirror_pending:
            nd._mirror()  # own value, the values ahead and the suffix (all kept from before)
        prefix = _chain(self.prefix_back, self.behind, length)
        values = [(nd.kappa, nd.tau)] + nd.ahead
        if msg is not None:
            values[: len(msg.hints)] = list(msg.hints)
        if nd.index <= n - m:
            values = nd._solve_window(prefix, values)
            nd.local_solves += 1
        nd.kappa, nd.tau = values[0]
        if nd.index == n - 1:
            error, done = self._measure(prefix @ kin.element_transform(nd.kappa, nd.tau, length),
                                        sweep)
            return None, error, done
        # q_{s-m+1} .. q_s: the first leaves the next node's window, the rest are its behind
        full = self.behind + [(nd.kappa, nd.tau)]
        cut = max(0, len(full) - (m - 1))
        quat, pos = pose_to_wire(_chain(self.prefix_back, full[:cut], length))
        return ForwardMsg(quat, pos, full[cut:], values[1:m], base_error, base_done,
                          sweep), 0.0, False

    def on_backward(self, msg: BackwardMsg | None, sweep: int, tip_error: float,
                    tip_done: bool) -> tuple[BackwardMsg | None, float, bool]:
        """Backward step of measurement number ``sweep`` (2 k in sweep k). Returns the
        message to the base, or None at node 0 with its measurement."""
        from .ik import pose_from_wire

        nd = self.node
        m, length = nd.window, nd.prob.length
        if msg is not None:
            nd.note_error(msg.error, msg.done, sweep - 1)
            tip_error, tip_done = msg.error, msg.done
        if tip_done:
            # the tip met the goal: a short pass that only tells the base (no window moves;
            # the pose fields stand for none)
            if nd.index == 0:
                nd.note_error(tip_error, True, sweep)
                return None, tip_error, True
            return BackwardMsg(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), [], [], tip_error,
                               True, sweep), 0.0, False
        if msg is not None:
            nd.suffix = pose_from_wire(msg.quat, msg.position)
            nd.ahead = list(msg.ahead)
        if nd.mirror_pending:
            # the suffix and the values ahead came mirrored from the node after; what this
            # node kept from the forward pass is turned here
            nd.kappa = -nd.kappa
            self.behind = [(-k, t) for k, t in self.behind]
            self.prefix_back = MIRROR @ self.prefix_back @ MIRROR
            nd.mirror_pending = False
        beyond = _chain(np.eye(4), nd.ahead, length) @ nd.suffix  # the chain after j
        values = self.behind + [(nd.kappa, nd.tau)]
        if msg is not None and msg.hints:
            values[len(values) - len(msg.hints):] = list(msg.hints)[-len(values):]
        if len(values) == m:
            saved = nd.suffix
            nd.suffix = beyond
            values = nd._solve_window(self.prefix_back, values)
            nd.suffix = saved
            nd.local_solves += 1
        nd.kappa, nd.tau = values[-1]
        if nd.index == 0:
            tip = kin.element_transform(nd.kappa, nd.tau, length) @ beyond
            error, done = self._measure(tip, sweep)
            return None, error, done
        out = nd.make_suffix(tip_error, tip_done, sweep)
        return BackwardMsg(out.quat, out.position, out.ahead, values[:-1], tip_error, tip_done,
                           sweep), 0.0, False


def solve_symmetric(prob: _Problem, kappa: FloatArray, tau: FloatArray, window: int,
                    opts: IKOptions, max_sweeps: int, stall: int,
                    passes: list[str] | None = None,
                    ) -> tuple[FloatArray, FloatArray, bool, bool, int, int, int, int, int,
                               list[float]]:
    """The schedule of the module docstring; returns what ``ik._solve_distributed`` does
    (history: the error after every pass, the first entry the start's). ``passes``, if
    given, receives the kind of every pass after the goal: "carry" (a bent start's
    suffixes), "forward", "backward" or "done" (the tip met the goal: a pass that only says
    so)."""
    from .ik import Node, first_pass, goal_message_bytes, suffix_message_bytes

    log = passes if passes is not None else []
    n = kappa.shape[0]
    base = [Node(i, n, window, prob, float(kappa[i]), float(tau[i]), opts, 2 * stall)
            for i in range(n)]
    nodes = [SymmetricNode(b) for b in base]
    messages, nbytes = n - 1, (n - 1) * goal_message_bytes()
    if first_pass(base, kappa, tau):
        messages += n - 1
        nbytes += (n - 1) * suffix_message_bytes(window)
        log.append("carry")
    history = [math.sqrt(prob.cost(kin.tip_pose(kappa, tau, prob.length)))]
    base_error, base_done = math.inf, False
    converged = stalled = False
    sweeps = 0
    while not converged and sweeps < max_sweeps:
        sweeps += 1
        fwd: ForwardMsg | None = None
        tip_error, tip_done = math.inf, False
        for node in nodes:
            fwd, tip_error, tip_done = node.on_forward(fwd, 2 * sweeps - 1, base_error,
                                                       base_done)
        bwd: BackwardMsg | None = None
        for node in reversed(nodes):
            bwd, base_error, base_done = node.on_backward(bwd, 2 * sweeps, tip_error, tip_done)
        messages += 2 * (n - 1)
        nbytes += (n - 1) * (pass_message_bytes(window) + (
            done_message_bytes() if tip_done else pass_message_bytes(window)))
        log += ["forward", "done" if tip_done else "backward"]
        history += [tip_error, base_error]
        converged = base_done
        if not converged and base[0].stalled:
            stalled = True
            break
    k_out = np.array([b.kappa for b in base])
    t_out = np.array([b.tau for b in base])
    return (k_out, t_out, converged, stalled, sweeps, sum(b.local_solves for b in base),
            messages, nbytes, base[0].escapes, history)
