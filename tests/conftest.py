import os
import sys

# Make the shared helpers (taylor.py) importable as `from taylor import ...`.
sys.path.insert(0, os.path.dirname(__file__))
