"""What reports on a trained run: evaluating its checkpoint, the failure probe, videos, the claims."""
