"""People stage: find, mask and track the person in every frame.

Backends: `lite` (BlazePose GHUM full from the mediapipe wheel: 33 landmarks, metric world
landmarks and a person mask per frame; single person).
"""

from .base import BLAZEPOSE_NAMES, PeopleTrack
from .lite import detect_people

__all__ = ["BLAZEPOSE_NAMES", "PeopleTrack", "detect_people"]
