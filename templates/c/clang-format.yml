# Style of the generated C (the repository's .clang-format links here). gen/codegen/cformat.py pipes
# every rendered .c and .h through the clang-format of the PyPI wheel (pinned in pyproject.toml) with
# this file, so the output is formatted alike on every machine; tests/codegen/test_c_form.py checks
# that firmware/ is a fixed point of it and that no line exceeds ColumnLimit.
BasedOnStyle: LLVM
Language: Cpp
ColumnLimit: 100
IndentWidth: 4
ContinuationIndentWidth: 4
UseTab: Never
BreakBeforeBraces: Linux
AllowShortFunctionsOnASingleLine: None
AllowShortIfStatementsOnASingleLine: Never
AllowShortLoopsOnASingleLine: false
AllowShortBlocksOnASingleLine: Never
AllowShortCaseLabelsOnASingleLine: false
PointerAlignment: Right
SpacesBeforeTrailingComments: 2
AlignTrailingComments: true
AlignConsecutiveMacros: None
ReflowComments: true
SortIncludes: Never
IncludeBlocks: Preserve
IndentPPDirectives: None
BinPackArguments: true
BinPackParameters: true
Cpp11BracedListStyle: false
MaxEmptyLinesToKeep: 1
KeepEmptyLinesAtTheStartOfBlocks: false
