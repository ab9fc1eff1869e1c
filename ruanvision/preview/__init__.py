"""The cameras live, before a campaign: aiming them and checking what they see.

- :mod:`.live`: every set of frames tracked, its markers compared with the rig's
  rest pose, explained (a :class:`~.live.PreviewFrame` each), and what changes
  said on the way.
- :mod:`.recording`: the Rerun stream of those frames (to a viewer or a file).
"""
