"""The mission record: MCAP files the Foxglove app opens as they are, and a manifest
whose hash chain shows whether any file was altered or is missing."""
