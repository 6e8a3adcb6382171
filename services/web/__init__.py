"""`ctxnav play`'s web pages: play the evaluation episodes in a browser, watch recorded ones, export videos."""
