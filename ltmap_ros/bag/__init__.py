"""rosbag2 bags: a reader for MCAP (and .db3) bags, CDR messages, and the synthetic bag writer.

Import the modules by full path (``from ltmap_ros.bag.reader import BagReader``); this package
file stays empty of imports so that ``ltmap --help`` does not load ``mcap`` or ``rosbags``.
"""
