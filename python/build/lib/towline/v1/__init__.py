"""Generated towline.v1 messages and stubs."""
