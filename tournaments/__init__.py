"""Matches between saved checkpoints and the ratings computed from them."""
