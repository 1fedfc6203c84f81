"""Simulator: MuJoCo model of the PhantomX and its AX-12As, terrains, and the emulated AX-12A
bus (ax12_emulator: the servos' protocol on a pty, with or without the MuJoCo robot behind it)."""
