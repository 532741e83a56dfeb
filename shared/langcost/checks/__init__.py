"""Checks of the whole system through a real local stack: the acceptance check and the demo.

They start the processes, talk to them only over zenoh as a user would, and exit non-zero when
the stack does not do what it should.
"""
