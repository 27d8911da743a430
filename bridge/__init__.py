"""The thin bridge to hardware: numpy, pyserial and sockets only at run time (no jax, flax or optax)."""
