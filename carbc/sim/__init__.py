"""The simulator side: the CarRacing env and its transforms, the scripted expert, the worker pool."""
