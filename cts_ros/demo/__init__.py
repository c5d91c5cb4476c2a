"""``cts_demo``, the whole stack on one machine: main (the command line and the run), processes (starting,
stopping and metering the children), recorder (the demo's node and its rosbag2), supervise (watching the stack
until the task ends or a part fails), analysis (figures and plots from the recording), report (the summary)."""
