"""Frame sources: V4L2, RTSP, video files and image folders; latest-frame readers."""
