"""Camera frame sources. Import a backend module directly (kept lazy: PyAV / OpenCV load only
when used): ``companion.camera.rtp.RtpH264Source``, ``companion.camera.opencv_source.OpenCvSource``;
the interface is ``companion.camera.base.FrameSource``."""
