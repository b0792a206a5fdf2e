"""The teacher: nearest-neighbour Q-learning over first-person states (DESIGN section 5)."""
