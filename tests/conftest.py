import sys
from pathlib import Path

# Test helpers (meshcat_html) live beside the tests.
sys.path.insert(0, str(Path(__file__).parent))
