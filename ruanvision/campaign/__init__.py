"""Campaigns: plans (data), the runner that executes them, the journal that keeps them."""
