"""Networks. Decoders share one interface: (params, window (W, C)) -> future positions (T, D)."""
