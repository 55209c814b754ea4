"""A trained high-level controller, loaded for play: its actor, motion VAE and task settings."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from tennislab.config import from_dict
from tennislab.control.env import TaskConfig
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.errors import UserError
from tennislab.rl.ppo import load_actor
from tennislab.rl.vecenv import policy_observation

SHIPPED = Path("models/control")


def shipped_policy(style: str) -> Path:
    """The shipped controller of a player style."""
    return SHIPPED / style / "policy.pt"


@dataclasses.dataclass
class Controller:
    """The deterministic policy (action mean) of a high-level checkpoint and what it was trained with."""

    actor: torch.nn.Module
    embedding: MotionEmbedding
    task: TaskConfig
    """the training task (observation layout, character and reward settings)"""
    meta: dict
    path: Path
    embedding_file: Path
    """where its motion VAE was read from"""

    @property
    def style(self) -> str:
        return self.embedding.style

    @classmethod
    def load(cls, path: str | Path) -> "Controller":
        path = Path(path)
        actor, state = load_actor(path)
        meta = state.get("meta", {})
        if meta.get("task") != "tennis":
            raise UserError(f"{path} is not a high-level tennis controller (its task is {meta.get('task')!r})")
        embedding_file = Path(meta["embedding"])
        if not embedding_file.is_file():
            # A shipped policy (models/control/STYLE/policy.pt) sits beside models/embedding/STYLE/.
            folders = path.resolve().parents
            shipped = folders[2] / "embedding" / meta["style"] / "mvae.pt" if len(folders) > 2 else None
            if shipped is None or not shipped.is_file():
                raise UserError(f"{path}: its motion VAE {embedding_file} is not found (a relative path is taken from the "
                                f"current folder; a shipped controller also looks in models/embedding/{meta['style']}/ beside models/control/)")
            embedding_file = shipped
        return cls(actor=actor, embedding=MotionEmbedding.load(embedding_file), task=from_dict(TaskConfig, meta["env"]),
                   meta=meta, path=path, embedding_file=embedding_file)

    def with_constraints(self, aim_face: bool | None = None, reach_ball: bool | None = None) -> "Controller":
        """This controller playing with the face aim (`ConstraintConfig.aim_face`) and the racket
        reach (`ConstraintConfig.reach_ball`) on or off; None: as it was trained."""
        given = {name: on for name, on in (("aim_face", aim_face), ("reach_ball", reach_ball)) if on is not None}
        if not given:
            return self
        character = self.task.character
        constraints = dataclasses.replace(character.constraints, **given)
        task = dataclasses.replace(self.task, character=dataclasses.replace(character, constraints=constraints))
        return dataclasses.replace(self, task=task)

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(policy_observation(obs))
