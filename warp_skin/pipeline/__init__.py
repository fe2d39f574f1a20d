"""The frame pipeline: animation sources, the frames they give, chunked and clustered runs."""
