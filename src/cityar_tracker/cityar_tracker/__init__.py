"""The live graph: the cityar command, launcher, bags, bridge, orientation, position, pose, fusion."""
