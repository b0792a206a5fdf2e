"""The teacher: nearest-neighbour Q-learning over first-person states (docs/design.md §5)."""
