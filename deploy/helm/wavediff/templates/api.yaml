{{- $fullname := include "wavediff.fullname" . -}}
{{- $selector := include "wavediff.selector" (dict "root" . "component" "api") -}}
apiVersion: apps/v1
kind: Deployment
metadata:
  name: {{ $fullname }}-api
  labels:
    {{- include "wavediff.labels" . | nindent 4 }}
    app.kubernetes.io/component: api
spec:
  replicas: {{ .Values.api.replicas }}
  selector:
    matchLabels:
      {{- $selector | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "wavediff.metaLabels" . | nindent 8 }}
        {{- $selector | nindent 8 }}
      annotations:
        {{- if .Values.api.prometheusScrape }}
        prometheus.io/scrape: "true"
        prometheus.io/port: {{ .Values.api.port | quote }}
        prometheus.io/path: /metrics
        {{- end }}
        {{- with .Values.api.podAnnotations }}
        {{- toYaml . | nindent 8 }}
        {{- end }}
    spec:
      {{- with .Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      securityContext:
        {{- include "wavediff.podSecurity" . | nindent 8 }}
      # uvicorn closes open event streams within 5 s of SIGTERM (server/cli.py SHUTDOWN_GRACE_S)
      terminationGracePeriodSeconds: 30
      containers:
        - name: api
          image: "{{ .Values.image.repository }}:{{ .Values.image.tag }}"
          imagePullPolicy: {{ .Values.image.pullPolicy }}
          # Every model is named, so that jobs for a model whose workers are scaled to zero are accepted and
          # wait in its stream (the backlog the autoscaler reads) instead of being refused as unknown.
          args:
            - wavediff
            - serve
            - --host
            - 0.0.0.0
            - --port
            - {{ .Values.api.port | quote }}
            - --max-queue
            - {{ .Values.api.maxQueue | quote }}
            {{- range .Values.models }}
            - --model
            - {{ .name | quote }}
            {{- end }}
            {{- range .Values.api.extraArgs }}
            - {{ . | quote }}
            {{- end }}
          env:
            {{- include "wavediff.redisEnv" . | nindent 12 }}
            {{- if .Values.api.apiKeySecret.name }}
            - name: WAVEDIFF_API_KEY
              valueFrom:
                secretKeyRef:
                  name: {{ .Values.api.apiKeySecret.name }}
                  key: {{ .Values.api.apiKeySecret.key }}
            {{- end }}
            {{- with .Values.api.extraEnv }}
            {{- toYaml . | nindent 12 }}
            {{- end }}
          ports:
            - name: http
              containerPort: {{ .Values.api.port }}
              protocol: TCP
          # Ready once Redis answers: with workers=false, not waiting for a worker, which may be scaled to zero
          # until jobs arrive (and jobs arrive only through a ready API pod).
          readinessProbe:
            httpGet:
              path: /readyz?workers=false
              port: http
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 10
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            {{- toYaml .Values.api.resources | nindent 12 }}
          securityContext:
            {{- include "wavediff.containerSecurity" . | nindent 12 }}
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            {{- include "wavediff.redisCaMount" . | nindent 12 }}
      volumes:
        - name: tmp
          emptyDir: {}
        {{- include "wavediff.redisCaVolume" . | nindent 8 }}
      {{- with .Values.api.nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.api.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.api.affinity }}
      affinity:
        {{- toYaml . | nindent 8 }}
      {{- end }}
---
apiVersion: v1
kind: Service
metadata:
  name: {{ $fullname }}-api
  labels:
    {{- include "wavediff.labels" . | nindent 4 }}
    app.kubernetes.io/component: api
  {{- with .Values.api.service.annotations }}
  annotations:
    {{- toYaml . | nindent 4 }}
  {{- end }}
spec:
  type: {{ .Values.api.service.type }}
  selector:
    {{- $selector | nindent 4 }}
  ports:
    - name: http
      port: {{ .Values.api.service.port }}
      targetPort: http
      protocol: TCP
{{- if and .Values.api.podDisruptionBudget (gt (int .Values.api.replicas) 1) }}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: {{ $fullname }}-api
  labels:
    {{- include "wavediff.labels" . | nindent 4 }}
    app.kubernetes.io/component: api
spec:
  {{- toYaml .Values.api.podDisruptionBudget | nindent 2 }}
  selector:
    matchLabels:
      {{- $selector | nindent 6 }}
{{- end }}
