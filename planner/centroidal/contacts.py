"""Contacts and contact phases: plain data shared by every stage of a turn."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from planner.centroidal.settings import FRICTION_RAYS


@dataclass(frozen=True, eq=False)
class Contact:
    """An effector placed in the world.

    `rotation` / `translation` place the contact frame in the world; its z axis is the
    contact normal (pointing from the surface into the character). `local_points` are the
    contact points in that frame: the 4 corners of a surface contact, or the origin alone
    for a point contact. A spherical foot rolls, so its contact point is not fixed in the
    foot: the contact is placed at the sphere's lowest point (on the mat), and the IK holds
    the sphere's centre r above it along the normal (planner.wholebody.ik.contact_frame_target).
    """

    effector: str
    rotation: np.ndarray
    translation: np.ndarray
    local_points: np.ndarray
    friction: float

    @property
    def normal(self) -> np.ndarray:
        return self.rotation[:, 2]

    @property
    def points(self) -> np.ndarray:
        """Contact points in world coordinates, shape (k, 3)."""
        return self.local_points @ self.rotation.T + self.translation

    @functools.cached_property
    def rotated_points(self) -> np.ndarray:
        """The contact points relative to its origin, in world axes (k, 3): what each
        frame's contact error compares an effector with (a contact is placed once and
        checked on every frame it is held)."""
        return self.local_points @ self.rotation.T

    @functools.cached_property
    def at_origin(self) -> bool:
        """Every contact point at the contact's origin (a point foot's contact)."""
        return not self.local_points.any()

    @property
    def homogeneous(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.translation
        return T


def rectangle_corners(half_x: float, half_y: float) -> np.ndarray:
    return np.array(
        [[half_x, half_y, 0.0], [-half_x, half_y, 0.0], [-half_x, -half_y, 0.0], [half_x, -half_y, 0.0]]
    )


def surface_contact(
    effector: str, rotation, translation, half_x: float, half_y: float, friction: float
) -> Contact:
    return Contact(
        effector,
        np.asarray(rotation, float),
        np.asarray(translation, float),
        rectangle_corners(half_x, half_y),
        float(friction),
    )


def point_contact(effector: str, rotation, translation, friction: float) -> Contact:
    return Contact(
        effector,
        np.asarray(rotation, float),
        np.asarray(translation, float),
        np.zeros((1, 3)),
        float(friction),
    )


def friction_generators(contact: Contact, rays: int = FRICTION_RAYS) -> np.ndarray:
    """Unit generating rays of the linearised friction cone at each contact point.

    Returns V of shape (3, rays * k): columns for point 0 first, then point 1, ...
    The pyramid is inscribed in the Coulomb cone (edges on the cone), as in the paper.
    """
    mu = contact.friction
    angles = 2.0 * np.pi * np.arange(rays) / rays
    local = np.stack([mu * np.cos(angles), mu * np.sin(angles), np.ones(rays)])
    local /= np.linalg.norm(local, axis=0)
    world = contact.rotation @ local
    k = contact.local_points.shape[0]
    return np.tile(world, (1, k))


@dataclass(frozen=True)
class Phase:
    """A set of simultaneously active contacts (at most one per effector)."""

    contacts: tuple[Contact, ...] = field(default_factory=tuple)

    def __post_init__(self):
        names = [c.effector for c in self.contacts]
        if len(set(names)) != len(names):
            raise ValueError(f"an effector appears twice in a phase: {names}")

    @property
    def effectors(self) -> tuple[str, ...]:
        return tuple(c.effector for c in self.contacts)

    def __len__(self) -> int:
        return len(self.contacts)

    def contact(self, effector: str) -> Contact:
        for c in self.contacts:
            if c.effector == effector:
                return c
        raise KeyError(effector)

    def without(self, effector: str) -> Phase:
        if effector not in self.effectors:
            raise KeyError(effector)
        return Phase(tuple(c for c in self.contacts if c.effector != effector))

    def with_contact(self, contact: Contact) -> Phase:
        return Phase(tuple(c for c in self.contacts if c.effector != contact.effector) + (contact,))

    def points(self) -> np.ndarray:
        """All contact points, shape (n, 3)."""
        if not self.contacts:
            return np.zeros((0, 3))
        return np.vstack([c.points for c in self.contacts])

    def generators(self, rays: int = FRICTION_RAYS) -> np.ndarray:
        """Friction-cone generating rays of all points, shape (3, rays * n), same point order."""
        if not self.contacts:
            return np.zeros((3, 0))
        return np.hstack([friction_generators(c, rays) for c in self.contacts])
