"""The transfer module: rolls out episodes, gathers teacher ranks and local map descriptors, and
offers the distillation data set to any student (docs/design.md §7)."""
