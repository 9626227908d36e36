# no logger (tests, quick checks)
