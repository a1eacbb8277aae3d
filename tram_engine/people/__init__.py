"""People stage: find, mask and track every person in every frame.

Backends: `lite` (BlazePose GHUM full from the mediapipe wheel through the Tasks API: 33
landmarks, metric world landmarks and a mask per person per frame; several people, tracked by
identity).
"""

from .base import BLAZEPOSE_NAMES, People, PeopleTrack, load_people, save_people
from .lite import detect_people
from .select import select_people

__all__ = ["BLAZEPOSE_NAMES", "People", "PeopleTrack", "detect_people", "load_people", "save_people",
           "select_people"]
