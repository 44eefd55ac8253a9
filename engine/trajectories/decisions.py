"""Table 4.3: collisions between two agents predicted from FQA's fuzzy decisions alone (dissertation
§4.3.4), and from their distance alone as the sanity baseline.

Each ordered pair (s, r) of a Collisions scene gives one history: FQA's K decisions D_sr at every
step of a rollout fed the ground truth (`FQA.rollout_decisions`), or the distance |p_sr|. Row t
(the decisions that make the prediction of step t + 1) is labelled 1 when s and r collide in the
interval ending at step t + 1 (`Simulation.pair_collided`): the collision that prediction has to
get right. Classifiers: an MLP on the last τ rows (τ = 1, 2, 3) and a GRU over the whole history,
trained with binary cross-entropy, the epoch picked on validation AUROC, scored on test by accuracy
at 0.5 and AUROC (with the base rate, the accuracy of always answering "no", beside them).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from engine.trajectories.batch import chunk_indices, collate
from engine.trajectories.models.fqa import FQA
from engine.trajectories.simulate import scenes_of
from engine.trajectories.simulation import Simulation

HORIZONS = (1, 2, 3)


@dataclass
class PairHistories:
    """Every ordered pair's history in a set of scenes."""

    features: torch.Tensor
    """[P, T, F] per pair and step: K decisions, or the distance (F = 1)"""
    valid: torch.Tensor
    """[P, T] bool: both agents present (every Collisions agent is, throughout)"""
    labels: torch.Tensor
    """[P, T] bool: the pair collides in the interval ending at step t + 1"""

    @property
    def positive_rate(self) -> float:
        return float(self.labels[self.valid].float().mean())


@torch.inference_mode()
def pair_histories(
    model: FQA | None, simulation: Simulation, indices: np.ndarray | list[int], pair_budget: int = 16_384
) -> PairHistories:
    """The pair histories of the chosen scenes: FQA's decisions with `model`, distances without.
    The distances' valid rows are every pair of present agents; with a dce model (`edge_distance`)
    the decisions' are only the pairs within it, so intersect the two to compare them row for row."""
    indices = list(indices)
    scenes = scenes_of(simulation, "collisions", indices)
    features, valid, labels = [], [], []
    for group in chunk_indices([scene.agents for scene in scenes], pair_budget):
        batch = collate([scenes[i] for i in group])
        steps = batch.steps - 1
        if model is not None:
            model.eval()
            _, decisions, pairs = model.rollout_decisions(batch, teacher_steps=batch.steps)  # [S, T, n, n, K]
        else:
            positions = batch.positions[:, :steps].view(batch.scenes, batch.slots, steps, 2)
            p_sr = positions[:, :, None] - positions[:, None, :]  # [S, n, n, T, 2]
            decisions = p_sr.norm(dim=-1, keepdim=True).permute(0, 3, 1, 2, 4)  # [S, T, n, n, 1]
            present = batch.mask[:, :steps].view(batch.scenes, batch.slots, steps).permute(0, 2, 1)
            no_self = ~torch.eye(batch.slots, dtype=torch.bool)
            pairs = present[:, :, :, None] & present[:, :, None, :] & no_self  # [S, T, n, n]
        features.append(decisions.permute(0, 2, 3, 1, 4).flatten(0, 2))  # [S n n, T, F]
        valid.append(pairs.permute(0, 2, 3, 1).flatten(0, 2))  # [S n n, T]
        collided = np.zeros((batch.scenes, batch.slots, batch.slots, steps), dtype=bool)
        for row, i in enumerate(group):
            keep = np.flatnonzero(
                simulation.exists[indices[i]]
            )  # the scene's agents, as scenes_of keeps them
            every = simulation.pair_collided(indices[i])  # [N, N, T + 1]
            agents = len(keep)
            collided[row, :agents, :agents] = every[np.ix_(keep, keep)][..., 1:]  # interval ending at t + 1
        labels.append(torch.from_numpy(collided).flatten(0, 2))
    return PairHistories(torch.cat(features), torch.cat(valid), torch.cat(labels))


def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """The area under the ROC curve: the probability that a random positive scores above a random
    negative (ties count half), from the ranks (Mann-Whitney U)."""
    scores, labels = np.asarray(scores, dtype=np.float64), np.asarray(labels, dtype=bool)
    positives, negatives = int(labels.sum()), int((~labels).sum())
    if not positives or not negatives:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    # average ranks over ties
    starts = np.flatnonzero(np.r_[True, sorted_scores[1:] != sorted_scores[:-1]])
    ends = np.r_[starts[1:], len(scores)]
    for start, end in zip(starts, ends, strict=True):
        ranks[order[start:end]] = (start + end + 1) / 2
    return float((ranks[labels].sum() - positives * (positives + 1) / 2) / (positives * negatives))


class WindowClassifier(nn.Module):
    """An MLP on the last τ rows of a history: [P, τ × F] -> logit."""

    def __init__(self, features: int, horizon: int, hidden: int = 32) -> None:
        super().__init__()
        self.horizon = horizon
        self.net = nn.Sequential(
            nn.Linear(features * horizon, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 1),
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """[P, T, F] -> [P, T] logits; rows before the τ-th see zeros before the history starts."""
        padded = nn.functional.pad(features, (0, 0, self.horizon - 1, 0))  # [P, T + τ - 1, F]
        windows = padded.unfold(1, self.horizon, 1)  # [P, T, F, τ]
        return self.net(windows.transpose(-1, -2).flatten(-2)).squeeze(-1)


class RecurrentClassifier(nn.Module):
    """A GRU over the whole history so far: [P, T, F] -> [P, T] logits."""

    def __init__(self, features: int, hidden: int = 32) -> None:
        super().__init__()
        self.gru = nn.GRU(features, hidden, batch_first=True)
        self.out = nn.Linear(hidden, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.out(self.gru(features)[0]).squeeze(-1)


@dataclass
class ProbeResult:
    accuracy: float
    auroc: float
    base_rate_accuracy: float
    """the accuracy of always answering 'no collision'"""
    balanced_accuracy: float
    """the mean of the true positive and true negative rates, at the threshold that maximises it on
    validation (with 0.75% positives, the 0.5 threshold answers 'no' almost always)"""
    threshold: float
    epochs: int
    best_epoch: int


def _scores(
    classifier: nn.Module, histories: PairHistories, batch: int = 4096
) -> tuple[np.ndarray, np.ndarray]:
    classifier.eval()
    with torch.inference_mode():
        logits = torch.cat(
            [
                classifier(histories.features[start : start + batch])
                for start in range(0, len(histories.features), batch)
            ]
        )
    rows = _scored_rows(histories)
    return torch.sigmoid(logits[rows]).numpy(), histories.labels[rows].numpy()


def _scored_rows(histories: PairHistories) -> torch.Tensor:
    """[P, T] the valid rows with τ_max rows of history: every classifier (the recurrent one too)
    is trained and scored on the same rows, from step τ_max - 1 on."""
    rows = histories.valid.clone()
    rows[:, : max(HORIZONS) - 1] = False
    return rows


def train_probe(
    classifier: nn.Module,
    train: PairHistories,
    val: PairHistories,
    test: PairHistories,
    epochs: int = 20,
    batch: int = 512,
    learning_rate: float = 3e-3,
    seed: int = 0,
) -> ProbeResult:
    """Fit `classifier` on `train` (BCE over valid rows), keep the epoch with the best validation
    AUROC, and score it on `test`."""
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.Adam(classifier.parameters(), lr=learning_rate)
    best, best_state, best_epoch = -1.0, copy.deepcopy(classifier.state_dict()), 0
    scored = _scored_rows(train)  # once, not per batch
    for epoch in range(1, epochs + 1):
        classifier.train()
        for rows in torch.randperm(len(train.features), generator=generator).split(batch):
            logits = classifier(train.features[rows])
            counted = scored[rows]
            if not counted.any():  # only self and padding pairs: no loss to take a step on
                continue
            loss = nn.functional.binary_cross_entropy_with_logits(
                logits[counted], train.labels[rows][counted].float()
            )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        score = auroc(*_scores(classifier, val))
        if score > best:
            best, best_state, best_epoch = score, copy.deepcopy(classifier.state_dict()), epoch
    classifier.load_state_dict(best_state)
    threshold = balanced_threshold(*_scores(classifier, val))
    probabilities, labels = _scores(classifier, test)
    return ProbeResult(
        accuracy=float(((probabilities > 0.5) == labels).mean()),
        auroc=auroc(probabilities, labels),
        base_rate_accuracy=float(1 - labels.mean()),
        balanced_accuracy=balanced_accuracy(probabilities, labels, threshold),
        threshold=threshold,
        epochs=epochs,
        best_epoch=best_epoch,
    )


def balanced_accuracy(scores: np.ndarray, labels: np.ndarray, threshold: float) -> float:
    """(true positive rate + true negative rate) / 2 of answering 'collision' above `threshold`."""
    predicted = scores > threshold
    return float((predicted[labels].mean() + (~predicted[~labels]).mean()) / 2)


def balanced_threshold(scores: np.ndarray, labels: np.ndarray) -> float:
    """The threshold (among the scores' percentiles) with the best balanced accuracy."""
    candidates = np.unique(np.quantile(scores, np.linspace(0.0, 0.999, 400)))
    return float(max(candidates, key=lambda threshold: balanced_accuracy(scores, labels, threshold)))
