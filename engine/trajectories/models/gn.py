"""Graph Networks: Battaglia et al., "Relational inductive biases, deep learning, and graph
networks", 2018, as Sanchez-Gonzalez et al.'s encoder -> recurrent GN -> decoder ("Graph networks as
learnable physics engines for inference and control", ICML 2018), with the dissertation's sizes
(§4.3.1.4): node embedding 10; input graph node / edge / global 10 / 1 / 1; state graph 45 / 8 / 8;
every update network two layers with a latent 32 and a ReLU; mean aggregation (sums diverged there).

Choices the thesis leaves open, ours: the input edge is the distance |p_sr| and the input global 0;
the recurrence updates each attribute by a GRU cell from its GN message (a "GRU-style" core); the
decoder's edge output has 8 features; the output node (2) is the offset to the next position.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from engine.trajectories.batch import SceneBatch
from engine.trajectories.models.base import TrajectoryModel, _mlp, masked_mean, sender_weights


@dataclass
class GNConfig:
    embedding: int = 10
    """the node encoder's output (the input graph's node attribute)"""
    node_state: int = 45
    edge_state: int = 8
    global_state: int = 8
    latent: int = 32
    """hidden width of every update network"""
    edge_distance: float | None = None
    """the dce variant: only edges between agents closer than this (model units; 0.5 in the thesis)"""
    center: bool = False
    """as FQAConfig.center"""
    inertia: bool = False
    """False: the offset to the next position (the thesis's baseline); True: Δv in FQA's rollout"""


class GN(TrajectoryModel):
    """Recurrent graph network over all ordered pairs of a scene. State: node [A, 45], edge
    [S, n, n, 8], global [S, 8]. Per-pair first layers are split into sender, receiver and pair terms,
    as FQA's, so no [pairs, features] tensor is built."""

    kind = "gn"

    def __init__(self, config: GNConfig | None = None) -> None:
        super().__init__()
        self.config = c = config or GNConfig()
        self.encoder = _mlp([2, c.latent, c.embedding])
        node = c.embedding + c.node_state  # a node reads its input and its state
        glob = 1 + c.global_state
        # core: edge message on [e_in, e, x_s, x_r, u], node on [x_r, mean_s e'_sr, u], global on
        # [mean_r v'_r, mean e', u], each a two-layer MLP then a GRU cell into its state
        self.edge_pair = nn.Linear(1 + c.edge_state, c.latent)
        self.edge_sender = nn.Linear(node, c.latent, bias=False)
        self.edge_receiver = nn.Linear(node, c.latent, bias=False)
        self.edge_global = nn.Linear(glob, c.latent, bias=False)
        self.edge_out = nn.Linear(c.latent, c.edge_state)
        self.edge_cell = nn.GRUCell(c.edge_state, c.edge_state)
        self.node_mlp = _mlp([node + c.edge_state + glob, c.latent, c.node_state])
        self.node_cell = nn.GRUCell(c.node_state, c.node_state)
        self.global_mlp = _mlp([c.node_state + c.edge_state + glob, c.latent, c.global_state])
        self.global_cell = nn.GRUCell(c.global_state, c.global_state)
        # decoder: a feed-forward GN on the state graph whose output node is 2 (the offset)
        self.decode_pair = nn.Linear(c.edge_state, c.latent)
        self.decode_sender = nn.Linear(c.node_state, c.latent, bias=False)
        self.decode_receiver = nn.Linear(c.node_state, c.latent, bias=False)
        self.decode_global = nn.Linear(c.global_state, c.latent, bias=False)
        self.decode_edge_out = nn.Linear(c.latent, c.edge_state)
        self.decode_node = _mlp([c.node_state + c.edge_state + c.global_state, c.latent, 2])

    def step(
        self,
        state: Any,
        position: torch.Tensor,
        present: torch.Tensor,
        velocity: torch.Tensor,
        batch: SceneBatch,
        prepared: Any,
    ) -> tuple[Any, torch.Tensor]:
        c = self.config
        scenes, slots = batch.scenes, batch.slots
        if state is None:  # built at the first step, which knows the batch's scenes
            state = (
                position.new_zeros(batch.agents, c.node_state),
                position.new_zeros(scenes, slots, slots, c.edge_state),
                position.new_zeros(scenes, c.global_state),
            )
        nodes, edges, globals_ = state
        weight, p_sr = sender_weights(position, present, batch, c.edge_distance)  # [S, n, n], [S, n, n, 2]
        receivers = present.view(scenes, slots).to(position.dtype)  # [S, n]
        x = torch.cat([self.encoder(position), nodes], dim=-1).view(scenes, slots, -1)  # [S, n, 10 + 45]
        u = torch.cat([globals_.new_zeros(scenes, 1), globals_], dim=-1)  # [S, 1 + 8]
        # edges
        pair_in = torch.cat([p_sr.norm(dim=-1, keepdim=True), edges], dim=-1)  # [S, n, n, 1 + 8]
        inner = (
            self.edge_pair(pair_in)
            + self.edge_sender(x)[:, :, None]
            + self.edge_receiver(x)[:, None, :]
            + self.edge_global(u)[:, None, None]
        )
        message = self.edge_out(torch.relu(inner))  # [S, n, n, 8]
        edges = self.edge_cell(message.flatten(0, 2), edges.flatten(0, 2)).view_as(edges)
        # nodes: the mean over each receiver's senders
        incoming = masked_mean(edges, weight, dim=1)  # [S, n_r, 8]
        node_message = self.node_mlp(torch.cat([x, incoming, u[:, None].expand(-1, slots, -1)], dim=-1))
        nodes = self.node_cell(node_message.flatten(0, 1), nodes)  # [A, 45]
        # global: the mean over present nodes and counted edges
        in_nodes = nodes.view(scenes, slots, -1)
        node_mean = masked_mean(in_nodes, receivers, dim=1)  # [S, 45]
        counted = weight * receivers[:, None, :]
        edge_mean = masked_mean(edges.flatten(1, 2), counted.flatten(1, 2), dim=1)  # [S, 8]
        globals_ = self.global_cell(self.global_mlp(torch.cat([node_mean, edge_mean, u], dim=-1)), globals_)
        # decoder
        decoded = self.decode_edge_out(
            torch.relu(
                self.decode_pair(edges)
                + self.decode_sender(in_nodes)[:, :, None]
                + self.decode_receiver(in_nodes)[:, None, :]
                + self.decode_global(globals_)[:, None, None]
            )
        )  # [S, n, n, 8]
        decoded_in = masked_mean(decoded, weight, dim=1)  # [S, n_r, 8]
        out = self.decode_node(
            torch.cat([in_nodes, decoded_in, globals_[:, None].expand(-1, slots, -1)], dim=-1)
        )  # [S, n, 2]
        return (nodes, edges, globals_), out.reshape(batch.agents, 2)
