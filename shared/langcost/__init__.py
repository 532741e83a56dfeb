"""langcost: correct a robot's motion plan with natural-language feedback.

An implementation of "Correcting Robot Plans with Natural Language Feedback"
(Sharma et al., RSS 2022): a network maps (text, top-down image, robot state)
to a cost map C and a mask M; C*M joins the cost of a batched MPPI planner.
"""

__version__ = "0.1.0"
