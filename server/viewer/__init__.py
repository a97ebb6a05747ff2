"""The 3D view: the hand scene in viser, one scene per browser tab, behind the server's authenticated proxy."""
