"""`tennislab humanoid`: write one player's generated MJCF, to inspect it (e.g. in MuJoCo's viewer).

The XML is an export of the spec that build_model compiles, not a source: the model is always
generated in code.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from tennislab.config import write_resolved_config
from tennislab.errors import UserError
from tennislab.humanoid.builder import HumanoidConfig, add_ground, build_spec
from tennislab.io import write_text


@dataclasses.dataclass
class ExportArgs:
    out: Path = Path("humanoid.xml")
    """MJCF file to write; its resolved config goes beside it as <name>.config.json"""
    player: HumanoidConfig = dataclasses.field(default_factory=HumanoidConfig)
    ground: bool = True
    """add a ground plane and a light (a standalone scene)"""


def export_xml(cfg: HumanoidConfig, ground: bool = True) -> str:
    spec = build_spec(cfg)
    if ground:
        add_ground(spec)
    spec.compile()
    return spec.to_xml()


def run(args: ExportArgs) -> None:
    if args.out.suffix.lower() != ".xml":
        raise UserError(f"--out must name an .xml file, got {args.out}")
    if not args.out.parent.is_dir():
        raise UserError(f"output folder {args.out.parent} does not exist")
    xml = export_xml(args.player, args.ground)
    write_text(args.out, xml)
    write_resolved_config(args, args.out.parent, name=args.out.stem + ".config.json")
    print(f"wrote {args.out}")
