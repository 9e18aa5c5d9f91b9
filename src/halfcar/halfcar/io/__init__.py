"""Files in and out: rosbag2 (format, read, write, repair, play), the phones' own exports, the
measured series beside the IMU, scenario and vehicle files, and resampling to the model rate.
"""
