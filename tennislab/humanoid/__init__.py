"""The simulated tennis player: skeleton, body-shape model and MuJoCo builder."""
