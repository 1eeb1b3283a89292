import os
import sys

# the tests import shared analytic scenes from tests/scenes.py
sys.path.insert(0, os.path.dirname(__file__))
