# expect-param: FILE
# expect-message: empty
