"""sga: 3D scene graph alignment."""
