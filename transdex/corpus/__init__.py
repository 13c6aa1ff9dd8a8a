"""The pre-training corpus seen from the learning side: query points and their labels."""
