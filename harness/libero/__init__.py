"""LIBERO: its task registry (here, importable anywhere) and a benchmark client that runs in
LIBERO's own environment (robosuite 1.4) and talks to `thaw serve`."""
