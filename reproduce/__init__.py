"""`thaw reproduce`: the whole recipe end to end, an application on top of every package."""
