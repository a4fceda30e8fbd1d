"""Deployment: certificates of the secure profile, docker-compose files."""
