"""Dataset splits: avatar / train / val / test sequences per subject."""
