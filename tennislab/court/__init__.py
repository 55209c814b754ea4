"""The tennis court: ITF dimensions in the court frame, lines, net and in/out tests."""

from tennislab.court.geometry import *  # noqa: F401,F403
