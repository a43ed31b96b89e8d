"""Robot descriptions shipped with spray-stack: one directory per robot (URDF + robot.yaml).

A package only so the descriptions install with the wheel, beside ``stack``; the code finds
them by path (``stack.io.shipped_dir``) and never imports this generic name.
"""
