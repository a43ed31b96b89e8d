"""Demo cell scenarios (YAML) shipped with spray-stack; `spraystack run` uses hood.yaml.

A package only so the scenarios install with the wheel and are found without a checkout.
"""
