"""Scenario, HIL and sweep files to frozen specs; imports only orchestrator.errors and the contract."""
