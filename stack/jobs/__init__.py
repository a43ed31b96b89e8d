"""Orchestration of the commands: ``paths``, ``plan`` and ``run``, one module each."""
