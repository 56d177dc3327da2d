"""link: the fleet data link.

Will own the MAVLink dialect, packet encryption, replay protection, UDP
endpoints and key files. Empty for now: the link is not built yet.
"""
