"""References to track: the arm's periodic path, the crane's flatness-based moves and the
reference mobile robot."""
