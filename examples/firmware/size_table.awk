# Code size and stack use of the generated functions, one table row per function.
# Input: first `nm -S -t d` output (stdin, "-"), then the .su files of gcc -fstack-usage, whose
# lines "file.c:line:col:function<TAB>bytes<TAB>kind" come in source order and set the row order.
BEGIN {
    FS = "[ \t]+"
    printf "%-36s %12s %13s\n", "function (float, Cortex-M4F)", "code (bytes)", "stack (bytes)"
}
FILENAME == "-" {
    if (NF == 4 && ($3 == "T" || $3 == "t")) {
        name = $4
        sub(/\.[0-9]+$/, "", name)  # a compiler clone: nm "f.constprop.0", -fstack-usage "f.constprop"
        code[name] += $2 + 0
    }
    next
}
FNR == 1 {
    if (model != "") total()
    model = FILENAME
    sub(/.*\//, "", model)
    sub(/_f32\.su$/, "", model)
    printf "\n"
    model_code = 0
}
{
    split($0, field, "\t")
    n = split(field[1], where, ":")
    fn = where[n]
    printf "%-36s %12d %13s\n", fn, code[fn], field[2] " " field[3]
    model_code += code[fn]
}
END {
    total()
    print "\nstack: each function's own frame (gcc -fstack-usage). Add the callees' frames: <model>_f32_rk4"
    print "calls <model>_f32_f at -Os, and otherwise its _rk4_sincos where gcc kept a copy (it writes its four"
    print "stages out); the functions call sinf/cosf"
    print "(newlib) unless the model has no trigonometry. A name with a suffix (.constprop) is a copy gcc made."
}
function total() {
    printf "%-36s %12d\n", model " (all)", model_code
}
