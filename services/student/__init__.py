"""The student: an MLP on local map descriptors, trained from the transfer module's data set."""
