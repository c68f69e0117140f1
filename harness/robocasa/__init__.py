"""RoboCasa-GR1: its task registry (here, importable anywhere) and a benchmark client that runs in
RoboCasa's own environment (its robosuite fork, numpy 2) and talks to `thaw serve`."""
