"""The room: gravity and the room's axes from the photos' lines, primitives snapped to them, plane kinds,
and the layout (plane dimensions, walls, the floor polygon).  `frame` owns the `Gravity` type and the z-up
world frame built from it (docs/api.md, result.json `gravity`)."""
