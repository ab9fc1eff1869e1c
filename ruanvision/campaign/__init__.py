"""Campaigns: plans (data), the runner that executes them, the documents it emits, their outputs.

- :mod:`.plan`       steps of actions (heat, settle, capture, release, cool), durations, limits
- :mod:`.runner`     executes a plan on a driver, cameras, a tracker and a clock; emits documents
- :mod:`.documents`  the frozen documents, the subscriber protocol, the dispatcher (journal first)
- :mod:`.records`    what the journal keeps of a step, typed (one ``to_dict`` / ``from_dict`` each)
- :mod:`.measure`    a step's frames to its measurement: movement, quality, median, spread, arcs
- :mod:`.journal`    the append-only journal file: read (every line checked), create, append durably
- :mod:`.outputs`    the journal and ``measurements.csv`` as subscribers; frames checked
- :mod:`.recording`  the Rerun recording as a subscriber
- :mod:`.folder`     one writer per folder (its lock), writes swapped in whole, ``kept/``
- :mod:`.session`    the campaign folder: create, load, rebuild the outputs (a transaction), run
- :mod:`.repair`     a folder checked before a resume; frames recovered, steps set aside
- :mod:`.estimate`   how long a run will take: its waiting, plus its frames at costs timed now
"""
