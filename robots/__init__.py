"""Robot descriptions shipped with spray-stack: one directory per robot (URDF + robot.yaml).

A package only so the descriptions install with the wheel and are found without a checkout.
"""
