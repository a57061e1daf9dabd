"""An external simulator for config/problems/example_bar.yaml: one JSON request on stdin, one
JSON answer on stdout. Noise of relative spread `tolerance` models an imprecise solver."""

import json
import random
import sys

req = json.load(sys.stdin)
e = req["input"]
u = sum((1.0 / len(e)) / ei for ei in e)
rng = random.Random(hash(tuple(e)) & 0xFFFFFFFF)
print(json.dumps({"qois": [u * (1.0 + req["tolerance"] * rng.gauss(0.0, 1.0))]}))
