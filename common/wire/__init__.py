"""The wire: key expressions, messages, Zenoh sessions and inboxes, the swarm view."""
