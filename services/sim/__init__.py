"""Simulator: MuJoCo model of the PhantomX and its AX-12As, and terrains."""
