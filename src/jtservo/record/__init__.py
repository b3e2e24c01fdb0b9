"""Run records: every run of jtservo writes one MCAP file that Foxglove and ROS 2 bag
tools open.

- :mod:`~jtservo.record.writer`: :class:`RunWriter`, the file being written (common-memory
  records as JSON, ROS 2 messages and images in CDR, metadata, attachments, merging of
  per-worker files), and builders of the standard ROS 2 messages.
- :mod:`~jtservo.record.reader`: :class:`RunReader`, decoded messages and stacked arrays.
- :mod:`~jtservo.record.schemas`: the JSON Schemas generated from the record schemas, and
  the ROS 2 message definitions.
"""

import lazy_loader

# The names are in __init__.pyi; each submodule loads when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
