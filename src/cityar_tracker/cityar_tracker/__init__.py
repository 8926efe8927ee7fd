"""The live graph: cityar command, launcher, bags, bridge, orientation, position, pose, fusion."""
