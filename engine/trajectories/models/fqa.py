"""Fuzzy Query Attention (FQA): Kamra, Zhu, Trivedi, Zhang, Liu, "Multi-agent Trajectory Prediction
with Fuzzy Query Attention", NeurIPS 2020 (the dissertation's chapter 4; SPEC §4).

Over 400 lines on purpose: as nanoGPT's model.py, the model beside its config and the frame helpers
only it uses, read as one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from engine.trajectories.batch import SceneBatch
from engine.trajectories.models.base import TrajectoryModel, _linear, _mlp, _unit

MAX_ROTATIONS = 12
FRAMES = ("scene", "agent", "heading")


@dataclass
class FQAConfig:
    """FQA and its thesis variants (SPEC §4; widths from the reference code)."""

    hidden: int = 32
    """LSTMCell hidden size, shared by all agents"""
    decisions: int = 8
    """fuzzy decisions per edge"""
    key_dim: int = 4
    """size of each decision's key and query"""
    response_dim: int = 6
    """size of each decision's yes/no response"""
    response_hidden: int = 41
    """hidden width of the response networks (41 in the code, 33 in the thesis text)"""
    attention: int = 32
    """size of the attention vector a_r"""
    human_knowledge: bool = False
    """FQA_hk: add the fixed decision sigmoid(3 v̂_srᵀ p̂_sr) with its own responses"""
    edge_distance: float | None = None
    """FQA_dce: only edges between agents closer than this (normalised units; the thesis used 0.5)"""
    interactions: bool = True
    """False: the NoIntr ablation (a_r = 0)"""
    use_decisions: bool = True
    """False: the NoDec ablation (responses straight from the edge features, same parameter count)"""
    inert: bool = False
    """True: the inert ablation (Δv = 0, the constant-velocity model)"""
    center: bool = False
    """subtract each scene's mean last observed position first (translation invariance across scenes)"""
    frame: str = "scene"
    """what an agent's own position reads as: 'scene', its position in the scene (the thesis; centred
    with `center`); 'agent', its displacement from where it was last observed (0 before it is first
    seen), so that where an agent stands in a wide scene cannot drive its prediction (edges still
    read the true p_sr); 'heading', the agent frame turned so that each agent's heading (its
    displacement over the observed steps) is the x axis, and every vector it reads (its own
    displacement, p_sr, p̂_sr) and its Δv expressed in that frame: equivariant to any rotation of the
    scene by construction while keeping a forward direction (a road's, a walker's), which averaging
    rotations would wash out. An agent with no heading (it has not moved, or was seen once) reads
    the scene's axes, so it, and through its messages its neighbours, are not equivariant"""

    rotations: int = 1
    """predict as the mean over this many rotations of the scene about its centre, each prediction
    rotated back (frame averaging, Puny et al., ICLR 2022): equivariant to those rotations for a model
    that reads no absolute position (agent frame, or centred), so a model trained on randomly rotated
    scenes keeps no preferred direction (a standing agent stays put). K rollouts' work, run as one"""
    zero_init: bool = False
    """start the Δv head's last layer at zero, so an untrained model is the constant-velocity model
    and training learns the residual over it"""
    still_distance: float | None = None
    """an agent that moved less than this (model units) from its first to its last observed step has
    no heading to act along: its Δv is zero, so it keeps its (near-zero) constant velocity instead of
    setting off in an arbitrary direction (a standing car or walker stays put)"""

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if not 1 <= self.rotations <= MAX_ROTATIONS:
            raise ValueError(f"rotations must be in [1, {MAX_ROTATIONS}]")
        if self.still_distance is not None and not self.still_distance > 0:
            raise ValueError("still_distance must be positive")


class FQA(TrajectoryModel):
    """Fuzzy Query Attention over all ordered pairs of agents in a scene (SPEC §4).

    Shapes: A agents, E edges, K decisions (8, or 9 with human knowledge), R response size (6).
    """

    kind = "fqa"
    EDGE_FEATURES = 8  # p_s, p_r, p_sr, p̂_sr: 4 vectors of 2

    def __init__(self, config: FQAConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or FQAConfig()
        hidden = config.hidden
        self.cell = nn.LSTMCell(2, hidden)
        features = self.EDGE_FEATURES + 4 * hidden  # [p_s, p_r, p_sr, p̂_sr, h_s, h_r, h_sr, ĥ_sr]
        self.total_decisions = config.decisions + (1 if config.human_knowledge else 0)
        response_out = self.total_decisions * config.response_dim
        if config.use_decisions:
            self.keys = nn.Linear(features, config.decisions * config.key_dim)
            self.queries = nn.Linear(features, config.decisions * config.key_dim)
            self.decision_bias = nn.Parameter(torch.zeros(config.decisions))
            self.yes = _mlp([2 + hidden, config.response_hidden, response_out], final_relu=True)
            self.no = _mlp([2 + hidden, config.response_hidden, response_out], final_relu=True)
        else:
            # NoDec: one response network on the full features, widened to FQA's parameter count
            decision_params = (
                2 * (features * config.decisions * config.key_dim + config.decisions * config.key_dim)
                + config.decisions
                + 2
                * ((2 + hidden + 1) * config.response_hidden + (config.response_hidden + 1) * response_out)
            )
            width = round((decision_params - response_out) / (features + 1 + response_out))
            self.responses = _mlp([features, width, response_out], final_relu=True)
        self.message = _mlp([response_out, config.attention], final_relu=True)
        self.attend = _mlp([config.attention, config.attention], final_relu=True)
        self.update = _mlp([2 + hidden + config.attention, 48, hidden])
        self.delta_v = _mlp([hidden, 16, 2])
        self._recorded: list[tuple[torch.Tensor, torch.Tensor]] | None = None
        """(decisions, valid pairs) of each step while `rollout_decisions` runs; None otherwise"""
        if config.zero_init:
            nn.init.zeros_(_linear(self.delta_v, 2).weight)
            nn.init.zeros_(_linear(self.delta_v, 2).bias)

    def step(
        self,
        state: Any,
        position: torch.Tensor,
        present: torch.Tensor,
        velocity: torch.Tensor,
        batch: SceneBatch,
        prepared: Any,
    ) -> tuple[Any, torch.Tensor]:
        config = self.config
        own = (
            position - prepared["anchor"] if "anchor" in prepared else position
        )  # [A, 2]: what the agent reads
        heading = prepared.get("heading")  # [A, 2]: (cos, sin) of each agent's frame, or None
        if heading is not None:
            own = _to_local(own, heading)
        hidden_tilde, cell = self.cell(own, state)  # [A, H]
        if not config.interactions:  # NoIntr
            attention = hidden_tilde.new_zeros(batch.agents, config.attention)
        elif batch.slots > 1:
            attention = self._attention(
                hidden_tilde, position, own, present, velocity, batch, prepared
            )  # [A, 32]
        else:  # lone agents: nobody to pool over, so the pooled vector is zero (as with absent senders)
            pooled = hidden_tilde.new_zeros(batch.agents, config.attention)
            attention = self.attend(pooled) * present[:, None].to(hidden_tilde.dtype)
        hidden = hidden_tilde + self.update(torch.cat([own, hidden_tilde, attention], dim=-1))  # [A, H]
        if config.inert:
            return (hidden, cell), torch.zeros_like(position)
        delta_v = self.delta_v(hidden)  # [A, 2], in the agent's frame with `frame='heading'`
        if heading is not None:
            delta_v = _to_world(delta_v, heading)
        if "moving" in prepared:
            delta_v = delta_v * prepared["moving"]
        return (hidden, cell), delta_v

    @property
    def makes_decisions(self) -> bool:
        """Whether this variant decides (not NoDec, NoIntr or inert, which `rollout_decisions` refuses)."""
        config = self.config
        return config.use_decisions and config.interactions and not config.inert

    def rollout_decisions(
        self, batch: SceneBatch, teacher_steps: int, total_steps: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The rollout of `forward`, with the fuzzy decisions that made it (Table 4.3 reads them).

        Returns (predictions [A, T, 2] as `forward`'s, decisions [S, T, n, n, K] of each ordered
        pair (sender, receiver) at each step, K = 8, or 9 with human knowledge, valid [S, T, n, n]:
        the pairs whose message counted, a present sender other than the receiver, within
        `edge_distance` if set, and a present receiver). With `rotations` > 1, the mean over the
        turned copies. Opt-in: `forward` records nothing and costs nothing more.
        """
        config = self.config
        if not self.makes_decisions:
            raise ValueError("this FQA variant (NoDec, NoIntr or inert) makes no decisions")
        self._recorded = []
        try:
            predicted = self(batch, teacher_steps, total_steps)
            recorded = self._recorded
        finally:
            self._recorded = None
        steps, slots = predicted.shape[1], batch.slots
        if not recorded:  # one slot per scene: no pairs, so no decisions were made
            shape = (batch.scenes, steps, slots, slots)
            return (
                predicted,
                predicted.new_zeros((*shape, self.total_decisions)),
                torch.zeros(shape, dtype=torch.bool),
            )
        decisions = torch.stack([decision for decision, _ in recorded], dim=1)  # [S', T, n, n, K]
        valid = torch.stack([pairs for _, pairs in recorded], dim=1)  # [S', T, n, n]
        turns = int(config.rotations)
        if turns > 1:  # the turned copies are K × S scenes of one rollout
            # a pair may count in one copy and not another (edge_distance on diverging rollouts):
            # the mean over the copies where it counted
            counted = valid.unflatten(0, (turns, -1))  # [K, S, T, n, n]
            weights = counted.to(decisions.dtype)[..., None]
            decisions = (decisions.unflatten(0, (turns, -1)) * weights).sum(0) / weights.sum(0).clamp_min(1)
            valid = counted.any(0)
        return predicted, decisions, valid

    def initial_held(self, positions: torch.Tensor, prepared: Any) -> torch.Tensor:
        # in its own frame an agent not yet seen reads 0 (its anchor), not the scene's origin
        return prepared["anchor"] if "anchor" in prepared else super().initial_held(positions, prepared)

    def prepare(self, batch: SceneBatch, teacher_steps: int) -> dict[str, torch.Tensor]:
        """The edge layers rearranged into per-agent and per-pair parts, once per rollout; with
        `frame='agent'` or 'heading', each agent's anchor (where it was last observed), and with
        'heading' its heading."""
        config, size = self.config, self.config.hidden
        no_self = 1 - torch.eye(
            batch.slots, dtype=batch.positions.dtype, device=batch.positions.device
        )  # [n, n]
        prepared = {"no_self": no_self}
        heading = config.frame == "heading"
        if config.frame in ("agent", "heading"):
            prepared["anchor"] = _anchors(batch.positions, batch.mask, teacher_steps)  # [A, 2]
        if heading or config.still_distance is not None:
            moved = _observed_displacement(batch.positions, batch.mask, teacher_steps)  # [A, 2]
            if heading:
                prepared["heading"] = _headings(moved)  # [A, 2]
            if config.still_distance is not None:
                still = moved.norm(dim=-1, keepdim=True) < config.still_distance
                prepared["moving"] = (~still).to(batch.positions.dtype)  # [A, 1]
        if config.use_decisions:
            key_query = torch.cat([self.keys.weight, self.queries.weight])  # [2 * 8 * 4, 8 + 4H]
            sender, receiver, unit = _split_edge_weight(key_query, size)
            prepared["agent_kq"] = torch.cat([sender, receiver]).T  # [4 + H, 2 * 64]: sender | receiver
            # 'heading': p_sr is read in the receiver's frame, a per-pair input beside the unit vectors
            prepared["pair_kq"] = (torch.cat([sender[:, :2], unit], dim=1) if heading else unit).T
            prepared["bias_kq"] = torch.cat([self.keys.bias, self.queries.bias])
            # first response layers on [p_sr, h_s] = W_p x_s + W_h h_s - W_p x_r, on agent features [x, d, h]
            first = torch.cat([_linear(self.yes, 0).weight, _linear(self.no, 0).weight])  # [2 * width, 2 + H]
            no_own = torch.zeros_like(first[:, :2])
            sender_part = torch.cat([first[:, :2], no_own, first[:, 2:]], dim=1)  # [2 * width, 4 + H]
            receiver_part = torch.cat([first[:, :2], no_own, torch.zeros_like(first[:, 2:])], dim=1)
            prepared["agent_response"] = torch.cat([sender_part, receiver_part]).T  # [4 + H, 4 * width]
            prepared["bias_response"] = torch.cat([_linear(self.yes, 0).bias, _linear(self.no, 0).bias])
            if heading:
                prepared["pair_response"] = first[:, :2].T  # [2, 2 * width] on p_sr in the receiver's frame
        else:
            first_layer = _linear(self.responses, 0)
            sender, receiver, unit = _split_edge_weight(first_layer.weight, size)
            prepared["agent_response"] = torch.cat([sender, receiver]).T  # [4 + H, 2 * width]
            prepared["pair_response"] = (torch.cat([sender[:, :2], unit], dim=1) if heading else unit).T
            prepared["bias_response"] = first_layer.bias
        return prepared

    def _attention(
        self,
        hidden: torch.Tensor,
        position: torch.Tensor,
        own: torch.Tensor,
        present: torch.Tensor,
        velocity: torch.Tensor,
        batch: SceneBatch,
        prepared: dict[str, torch.Tensor],
    ) -> torch.Tensor:
        """Attention a_r [A, 32] from the fuzzy decisions over every ordered pair of a scene.

        Shapes: S scenes of n slots; pair tensors are [S, n_sender, n_receiver, ...]. Every fully
        connected layer on the edge features is linear in per-agent terms except for the unit
        vectors, so those terms are computed per agent and broadcast over pairs: the same function
        as the reference code, without building the [pairs, 136] features. Each agent's features are
        [x, d, h]: its position in the scene x (for p_sr), what it reads as its own position d (x, or
        its displacement with `frame='agent'`) and its hidden state. With `frame='heading'`, p_sr is
        turned into the receiver's frame, so its terms are per pair (x reads 0).
        """
        config = self.config
        scenes, slots, size = batch.scenes, batch.slots, config.hidden
        heading = prepared.get("heading")
        in_scene = position.view(scenes, slots, 2)
        p_sr = in_scene[:, :, None] - in_scene[:, None, :]  # [S, n, n, 2]: sender minus receiver
        if heading is not None:  # in the receiver's frame, so no longer a difference of agent terms
            p_sr = _to_local(p_sr, heading.view(scenes, 1, slots, 2))
            position = torch.zeros_like(position)
        agent = torch.cat([position, own, hidden], dim=-1).view(scenes, slots, 4 + size)  # [S, n, 4 + H]
        in_hidden = hidden.view(scenes, slots, size)
        h_sr = in_hidden[:, :, None] - in_hidden[:, None, :]  # [S, n, n, H]
        units = torch.cat([_unit(p_sr), _unit(h_sr)], dim=-1)  # [S, n, n, 2 + H]: p̂, ĥ
        pair = units if heading is None else torch.cat([p_sr, units], dim=-1)  # [S, n, n, 2 + H (+ 2)]
        if config.use_decisions:
            detached = agent.detach()  # keys and queries read detached features (reference code)
            sender_kq, receiver_kq = (detached @ prepared["agent_kq"]).chunk(2, dim=-1)  # [S, n, 64] each
            pair_kq = torch.addmm(prepared["bias_kq"], pair.detach().flatten(0, 2), prepared["pair_kq"]).view(
                scenes, slots, slots, -1
            )  # [S, n, n, 64]
            pair_kq = pair_kq + sender_kq[:, :, None] + receiver_kq[:, None, :]
            keys, queries = pair_kq.unflatten(-1, (2, config.decisions, config.key_dim)).unbind(-3)
            decisions = torch.sigmoid((keys * queries).sum(-1) + self.decision_bias)  # [S, n, n, 8]
            if config.human_knowledge:
                v = velocity.view(scenes, slots, 2)
                v_sr = v[:, :, None] - v[:, None, :]  # [S, n, n, 2]
                if heading is not None:
                    v_sr = _to_local(v_sr, heading.view(scenes, 1, slots, 2))
                known = torch.sigmoid(3 * (_unit(v_sr) * units[..., :2]).sum(-1, keepdim=True)).detach()
                decisions = torch.cat([decisions, known], dim=-1)  # [S, n, n, 9]
            sender_part, receiver_part = (agent @ prepared["agent_response"]).chunk(2, dim=-1)  # [S, n, 2w]
            inner = (sender_part + prepared["bias_response"])[:, :, None] - receiver_part[:, None, :]
            if heading is not None:
                inner = inner + p_sr @ prepared["pair_response"]
            inner = torch.relu(inner)  # [S, n, n, 2 * width]
            inner_yes, inner_no = inner.chunk(2, dim=-1)
            shape = (*inner.shape[:-1], self.total_decisions, config.response_dim)
            yes = torch.relu(self.yes[2](inner_yes)).view(shape)  # [S, n, n, K, R]
            no = torch.relu(self.no[2](inner_no)).view(shape)  # [S, n, n, K, R]
            responses = torch.addcmul(no, decisions[..., None], yes - no).flatten(-2)  # D V_y + (1 - D) V_n
        else:
            # NoDec: the responses straight from the full edge features
            sender_part, receiver_part = (agent @ prepared["agent_response"]).chunk(2, dim=-1)
            inner = torch.relu(
                torch.addmm(prepared["bias_response"], pair.flatten(0, 2), prepared["pair_response"]).view(
                    scenes, slots, slots, -1
                )
                + sender_part[:, :, None]
                + receiver_part[:, None, :]
            )  # [S, n, n, width]
            responses = torch.relu(self.responses[2](inner))  # [S, n, n, K * R]
        present_slots = present.view(scenes, slots).to(hidden.dtype)  # [S, n]
        weight = present_slots[:, :, None] * prepared["no_self"]  # [S, n, n]: present senders, no self-edges
        if config.edge_distance is not None:
            weight = weight * (p_sr.norm(dim=-1) <= config.edge_distance).to(hidden.dtype)
        if self._recorded is not None and config.use_decisions:
            valid = (weight * present_slots[:, None, :]) > 0  # [S, n, n]: the receiver present too
            self._recorded.append((decisions.detach(), valid))
        messages = self.message(responses) * weight[..., None]  # [S, n, n, 32], >= 0 after the ReLU
        # max over senders; zero when a receiver has none (consistent because messages are >= 0)
        pooled = messages.amax(dim=1)  # [S, n, 32]
        attention = self.attend(pooled) * present_slots[..., None]  # [S, n, 32]
        return attention.reshape(scenes * slots, config.attention)


def _split_edge_weight(weight: torch.Tensor, size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A weight on [p_s, p_r, p_sr, p̂_sr, h_s, h_r, h_sr, ĥ_sr] as (sender, receiver, unit) weights on
    agent features [x, d, h]: W f_sr = W_s [x_s, d_s, h_s] + W_r [x_r, d_r, h_r] + W_u [p̂_sr, ĥ_sr],
    where p_s, p_r read the agents' own positions d and p_sr = x_s - x_r their positions in the scene."""
    w_ps, w_pr, w_psr, w_pu = weight[:, 0:2], weight[:, 2:4], weight[:, 4:6], weight[:, 6:8]
    h0 = 8
    w_hs, w_hr = weight[:, h0 : h0 + size], weight[:, h0 + size : h0 + 2 * size]
    w_hsr, w_hu = weight[:, h0 + 2 * size : h0 + 3 * size], weight[:, h0 + 3 * size :]
    sender = torch.cat([w_psr, w_ps, w_hs + w_hsr], dim=1)  # [out, 4 + H]
    receiver = torch.cat([-w_psr, w_pr, w_hr - w_hsr], dim=1)  # [out, 4 + H]
    return sender, receiver, torch.cat([w_pu, w_hu], dim=1)


def _anchors(positions: torch.Tensor, mask: torch.Tensor, teacher_steps: int) -> torch.Tensor:
    """[A, 2] each agent's position at its last observed step before `teacher_steps` (0 for an agent
    not observed by then: it is absent from every predicted step).

    The last observed position, not the first: the predicted steps read displacements that stay
    small, which scored better on unseen wide scenes (BENCHMARKS.md, "Locality"). The observed steps
    before it read a later (observed) position, so the thesis RMSE over all steps is optimistic for
    this frame; ADE/FDE, over the predicted steps only, are not affected."""
    steps = torch.arange(mask.shape[1], device=mask.device)
    observed = mask[:, :teacher_steps]
    last = torch.where(observed, steps[:teacher_steps], -1).amax(dim=1)  # [A]
    anchor = positions[torch.arange(positions.shape[0], device=positions.device), last.clamp(min=0)]
    return anchor * (last >= 0)[:, None].to(positions.dtype)


def _headings(moved: torch.Tensor) -> torch.Tensor:
    """[A, 2] (cos, sin) of each agent's heading, the direction of its observed displacement `moved`
    [A, 2]; (1, 0), the scene's own axes, for an agent that has not moved (or is not observed)."""
    length = moved.norm(dim=-1, keepdim=True)
    still = length <= 1e-6  # also catches an agent never observed (its displacement reads 0)
    east = torch.tensor([1.0, 0.0], dtype=moved.dtype, device=moved.device).expand_as(moved)
    return torch.where(still, east, moved / length.clamp_min(1e-6))


def _observed_displacement(positions: torch.Tensor, mask: torch.Tensor, teacher_steps: int) -> torch.Tensor:
    """[A, 2] each agent's displacement from its first to its last observed step before
    `teacher_steps` (0 for an agent not observed by then), detached: a property of the data."""
    steps = torch.arange(mask.shape[1], device=mask.device)
    observed = mask[:, :teacher_steps]
    first = torch.where(observed, steps[:teacher_steps], teacher_steps).amin(dim=1)
    first = first.clamp(max=teacher_steps - 1)  # [A]
    rows = torch.arange(positions.shape[0], device=positions.device)
    moved = _anchors(positions, mask, teacher_steps) - positions[rows, first] * observed.any(1)[:, None]
    return moved.detach()


def _to_local(vectors: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """Vectors [..., 2] in the scene's axes -> in the frame whose x axis is `heading` (cos, sin)."""
    cos, sin = heading[..., 0], heading[..., 1]
    x, y = vectors[..., 0], vectors[..., 1]
    return torch.stack([cos * x + sin * y, cos * y - sin * x], dim=-1)


def _to_world(vectors: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """The inverse of `_to_local`: into the frame of the opposite angle."""
    return _to_local(vectors, heading * heading.new_tensor([1.0, -1.0]))
