"""`shiftstack bench`: the filter's speed next to Open Image Denoise (`filter`), and the
streamed denoise next to the in-memory one on a large stack (`out_of_core`)."""
