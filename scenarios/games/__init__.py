"""Problem files of the paper's games (shipped as package data)."""
