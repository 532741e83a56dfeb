"""Running the planner over episodes, and the simulated user who corrects it.

Below both data generation and evaluation: datagen sweeps the planner and records where it
stalls, the evaluations run episodes with corrections, and both use the same runner and the
same corrector.
"""
