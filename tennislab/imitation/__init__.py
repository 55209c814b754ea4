"""imitation stage."""
