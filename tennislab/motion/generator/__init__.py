"""Procedural tennis motion: a generated library of full-body play in three player styles.

Entry points: `generate_clips(style, minutes, seed)` (an iterator of MotionClip) and the CLI
`tennislab motion generate --style rh1 --minutes 30 --out DIR` (library.run).
"""

from tennislab.motion.generator.library import GRIPS, GenerateArgs, generate_clips, mirror_clip_arrays, run
from tennislab.motion.generator.styles import STYLES, Style

__all__ = ["GRIPS", "GenerateArgs", "STYLES", "Style", "generate_clips", "mirror_clip_arrays", "run"]
